"""Calibration of the device profiles: count FLOPs once, store them, report prediction errors.

    python -m skyseg_edge.emulation.calibrate count    # rewrite flops_table.py (needs torch, the models)
    python -m skyseg_edge.emulation.calibrate report   # the paper's TX2 latencies against tx2-maxn

`count` builds every model of `skyseg_edge.models` with the paper's SDD class count and counts one
forward pass (`skyseg_edge.models.count_flops`) at each stored size; nodes only read the table.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from skyseg_edge.emulation.device import (
    DEVICE_PROFILES,
    MODEL_FAMILIES,
    PAPER_TX2_LATENCIES,
    DeviceProfile,
    model_gflops,
)

#: (H, W) sizes counted: every input size of the paper's settings (300x200 to 1200x800, W x H).
COUNTED_SIZES_HW: tuple[tuple[int, int], ...] = ((200, 300), (300, 400), (400, 600), (600, 800), (800, 1200))
#: The SDD setting's class count (the paper's calibration figures); the classifier is <1% of the FLOPs.
COUNTED_NUM_CLASSES = 23
COUNT_COMMAND = "python -m skyseg_edge.emulation.calibrate count"
TABLE_PATH = Path(__file__).with_name("flops_table.py")
#: The profile whose latencies are the paper's figures (the paper names no TX2 power mode).
PAPER_DEVICE = "tx2-maxn"


def count_table(
    model_names: Sequence[str], sizes_hw: Sequence[tuple[int, int]], num_classes: int
) -> dict[str, dict[tuple[int, int], int]]:
    """FLOPs of every model at every size."""
    from skyseg_edge.models import count_flops, create

    table: dict[str, dict[tuple[int, int], int]] = {}
    for name in model_names:
        model = create(name, num_classes=num_classes)
        table[name] = {size_hw: count_flops(model, size_hw) for size_hw in sizes_hw}
    return table


def render_table(table: dict[str, dict[tuple[int, int], int]], num_classes: int) -> str:
    """The source text of flops_table.py."""
    lines = [
        '"""Stored FLOP counts (2 per multiply-add) of one forward pass at batch 1, by model and (H, W).',
        "",
        f"Produced by `{COUNT_COMMAND}` (skyseg_edge.models.count_flops,",
        f"{num_classes} classes); regenerate with that command, do not edit by hand.",
        '"""',
        "",
        f"NUM_CLASSES = {num_classes}",
        "",
        "FLOPS: dict[str, dict[tuple[int, int], int]] = {",
    ]
    for name, counts in table.items():
        lines.append(f'    "{name}": {{')
        lines += [f"        ({height}, {width}): {flops:_}," for (height, width), flops in counts.items()]
        lines.append("    },")
    lines.append("}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Prediction:
    label: str
    calibrates: bool
    paper_ms: float
    predicted_ms: float

    @property
    def error(self) -> float:
        return self.predicted_ms / self.paper_ms - 1.0


def predictions(device: DeviceProfile) -> list[Prediction]:
    """The device model against every TX2 latency of the paper."""
    return [
        Prediction(
            label=point.label,
            calibrates=point.calibrates,
            paper_ms=point.latency_ms,
            predicted_ms=device.inference_ms(point.model_name, point.input_hw, wall_ms=0.0),
        )
        for point in PAPER_TX2_LATENCIES
    ]


def render_report(device: DeviceProfile) -> str:
    lines = [
        f"device {device.name}",
        "| paper figure | role | GFLOPs | paper ms | model ms | error |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for point, prediction in zip(PAPER_TX2_LATENCIES, predictions(device), strict=True):
        role = "calibrates" if point.calibrates else "validates"
        gflops = model_gflops(point.model_name, point.input_hw)
        lines.append(
            f"| {point.label} | {role} | {gflops:.2f} | {prediction.paper_ms:.1f} | "
            f"{prediction.predicted_ms:.1f} | {prediction.error:+.1%} |"
        )
    lines += [
        f"{family}: {calibration.model_name} {calibration.input_hw[1]}x{calibration.input_hw[0]} "
        f"{calibration.latency_ms} ms, effective throughput {calibration.throughput_gflop_s:.1f} GFLOP/s"
        for family, calibration in device.calibration.items()
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m skyseg_edge.emulation.calibrate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("action", choices=("count", "report"))
    args = parser.parse_args(argv)
    if args.action == "count":
        table = count_table(list(MODEL_FAMILIES), COUNTED_SIZES_HW, COUNTED_NUM_CLASSES)
        TABLE_PATH.write_text(render_table(table, COUNTED_NUM_CLASSES))
        print(f"wrote {TABLE_PATH}")
    else:
        print(render_report(DEVICE_PROFILES[PAPER_DEVICE]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
