"""What each follower's refinement adds, with the followers' adaptation and without it.

    python -m bench team_size [--quick] [--frames 24] [--leader-weights L.pt] [--follower-weights F.pt]

Flies the leader alone and L-F, L-2F, L-3F (oracle and attention selection, probability fusion)
over the first --frames scenes (default 24; --quick: 2) of the world of districts' validation
split, clean, with the paper's adaptation (LN on the leader, the followers' BN exchange) and
without it: the fused map's mIoU % and per-class IoU %, by team size. The world's own shipped
checkpoints unless the weights are given. On clean data adaptation has no shift to undo; a
follower that adapts on a cell of open land takes that cell's class mix for one (docs/evaluation.md).
"""

from __future__ import annotations

import numpy as np
import torch

from bench.harness import Options, markdown_table
from skyseg_edge.evaluation.evaluate import EvaluationSettings, evaluate, load_checkpoints
from skyseg_edge.evaluation.matrix import DEEPLAB_ROLE, LEADER_ROLE, PROBABILITY, Row, SwarmRun, Table
from skyseg_edge.metrics import iou_per_class, mean_iou
from skyseg_edge.models import shipped_weights
from skyseg_edge.pipeline import SelectionConfig

NAME = "team_size"
TITLE = "What each follower adds, adapted and not (world of districts, clean validation)"

DATASET = "districts"
FRAMES = 24
QUICK_FRAMES = 2
SELECTORS = ("oracle", "attention")
MAX_FOLLOWERS = 3
#: The open land's classes, shown in the Markdown table (the JSON has every class).
SHOWN_CLASSES = ("background", "tree", "grass")


def team_table() -> Table:
    """Leader only and L-F .. L-3F under each selector, each adapted and not."""
    rows = []
    for adapt in (True, False):
        rows.append(Row(f"leader only, adapt={adapt}", SwarmRun(followers=0, adapt=adapt)))
        for selector in SELECTORS:
            for followers in range(1, MAX_FOLLOWERS + 1):
                run = SwarmRun(followers=followers, selection=SelectionConfig(selector), adapt=adapt)
                rows.append(Row(f"{selector} L-{followers}F, adapt={adapt}", run, PROBABILITY))
    return Table(NAME, TITLE, tuple(rows))


def measure(options: Options) -> dict:
    torch.set_num_threads(options.threads)
    frames = options.pick("frames", FRAMES, QUICK_FRAMES)
    paths = {LEADER_ROLE: options.leader_weights or str(shipped_weights(LEADER_ROLE, DATASET)),
             DEEPLAB_ROLE: options.follower_weights or str(shipped_weights(DEEPLAB_ROLE, DATASET))}
    checkpoints = load_checkpoints(paths, [LEADER_ROLE, DEEPLAB_ROLE])
    table = team_table()
    settings = EvaluationSettings(frames=frames, dataset=DATASET, split="val", weathers=("clean",))
    results = evaluate(settings, checkpoints, (table,), show_progress=False).results["clean"]
    class_names = checkpoints[LEADER_ROLE].class_names
    rows = []
    for row in table.rows:
        run = row.run
        confusion = results[run].confusions[row.fusion]
        ious = iou_per_class(confusion)
        rows.append({
            "selection": run.selection.selector if run.followers else "",
            "followers": run.followers,
            "adapt": run.adapt,
            "miou": round(100.0 * mean_iou(confusion), 2),
            "iou": {name: (None if np.isnan(iou) else round(100.0 * float(iou), 2))
                    for name, iou in zip(class_names, ious)},
        })
    return {"dataset": DATASET, "split": "val", "frames": frames, "weights": paths, "rows": rows}


def markdown(result: dict) -> str:
    """One line per selection and team size: mIoU adapted and not, and the open land's IoUs."""
    by_key = {(row["selection"], row["followers"], row["adapt"]): row for row in result["rows"]}
    header = ["team", "mIoU adapted", "mIoU unadapted", "adaptation",
              *(f"{name} adapted / unadapted" for name in SHOWN_CLASSES)]
    lines = []
    for selection, followers, _ in (key for key in by_key if key[2]):
        adapted, unadapted = by_key[(selection, followers, True)], by_key[(selection, followers, False)]
        team = f"{selection} L-{followers}F" if followers else "leader only"
        lines.append([team, f"{adapted['miou']:.2f}", f"{unadapted['miou']:.2f}",
                      f"{adapted['miou'] - unadapted['miou']:+.2f}",
                      *(f"{adapted['iou'][name]:.2f} / {unadapted['iou'][name]:.2f}" for name in SHOWN_CLASSES)])
    return markdown_table(header, lines)
