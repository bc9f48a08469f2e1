"""What the leader's resolution alone costs, and what a follower's cell keeps, per class.

    python -m bench resolution            # 20 synthetic test scenes (--quick: 4), SDD and FloodNet settings
    python -m bench.resolution [--spec sdd:PATH] [--split test] [--count 20] [--floodnet]

Per-class IoU against the fused ground truth of the leader's ground truth taken down to its
resolution and back up, and of every cell's follower ground truth pasted into the fused map
(`skyseg_edge.data.resolution`), pooled over the first scenes of a split: the suite in the
data set's camera setting (SDD) and in the FloodNet one; `python -m bench.resolution` in one
setting of any data set, printed only.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from bench.harness import Options
from skyseg_edge.data.cameras import CameraSetup
from skyseg_edge.data.datasets import SPLITS, open_dataset
from skyseg_edge.data.resolution import ResolutionIoU, format_table, resolution_iou

NAME = "resolution"
TITLE = "Resolution: what the leader's resolution alone costs in IoU"

SCENES = 20
QUICK_SCENES = 4


def measure_setting(spec: str, split: str, count: int, setup: CameraSetup | None) -> tuple[ResolutionIoU, dict]:
    """The IoUs over the first `count` scenes of the split, in `setup` (None: the data set's)."""
    dataset = open_dataset(spec, split)
    setup = setup or dataset.camera
    result = resolution_iou((dataset[i] for i in range(min(count, len(dataset)))), setup)
    figures = {
        "dataset": dataset.name, "split": split, "scenes": result.scenes,
        "leader_hw": list(setup.leader_hw), "fused_hw": list(setup.fused_hw),
        "classes": [{"name": name, "leader_iou": _number(lead), "follower_iou": _number(follow)}
                    for name, lead, follow in zip(result.class_names, result.leader, result.follower)],
    }
    return result, figures


def _number(value: float) -> float | None:
    """A JSON number; None for NaN (a class absent from every scene)."""
    return None if math.isnan(value) else float(value)


def _heading(figures: dict) -> str:
    (leader_h, leader_w), (fused_h, fused_w) = figures["leader_hw"], figures["fused_hw"]
    return (f"{figures['scenes']} scenes of {figures['dataset']} ({figures['split']}), "
            f"leader {leader_w}x{leader_h}, fused {fused_w}x{fused_h}")


def measure(options: Options) -> dict:
    count = QUICK_SCENES if options.quick else SCENES
    settings = {"sdd": None, "floodnet": CameraSetup.floodnet()}
    return {setting: measure_setting("synthetic", "test", count, setup)[1] for setting, setup in settings.items()}


def markdown(result: dict) -> str:
    parts = []
    for setting, figures in result.items():
        names = tuple(row["name"] for row in figures["classes"])
        leader, follower = (np.array([math.nan if row[key] is None else row[key] for row in figures["classes"]])
                            for key in ("leader_iou", "follower_iou"))
        iou = ResolutionIoU(names, leader, follower, figures["scenes"])
        parts.append(f"{setting}: {_heading(figures)}\n\n{format_table(iou)}")
    return "\n\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.resolution", description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", default="synthetic", help="data set spec (default: synthetic)")
    parser.add_argument("--split", default="test", choices=SPLITS)
    parser.add_argument("--count", type=int, default=SCENES, help=f"number of scenes (default: {SCENES})")
    parser.add_argument("--floodnet", action="store_true", help="use the 400x300 FloodNet camera setting")
    args = parser.parse_args(argv)
    result, figures = measure_setting(args.spec, args.split, args.count,
                                      CameraSetup.floodnet() if args.floodnet else None)
    print(_heading(figures))
    print(format_table(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
