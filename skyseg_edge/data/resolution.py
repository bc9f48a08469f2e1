"""What the leader's resolution alone costs, and what a follower's cell keeps.

A perfect leader can do no better than its ground truth taken down to `leader_hw` and back up to
the fused map: small objects (vehicles, pools) lose pixels on the way. A follower's view of a cell
has the fused map's resolution there, so its ground truth pasted into the fused map is exact.
Both are compared with the fused ground truth, class by class, over a set of scenes
(`python -m bench resolution` measures it, docs/data.md).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from skyseg_edge.data.cameras import (
    CameraSetup,
    box_to_fused,
    follower_labels,
    fused_ground_truth,
    leader_labels,
    resize_labels,
    selection_cells,
)
from skyseg_edge.data.classes import IGNORE_INDEX


@dataclass(frozen=True)
class ResolutionIoU:
    """Per-class IoU `(C,)` in 0..1 against the fused ground truth (NaN: class absent)."""

    class_names: tuple[str, ...]
    leader: np.ndarray
    follower: np.ndarray
    scenes: int


def leader_roundtrip(scene, setup: CameraSetup) -> np.ndarray:
    """Ground truth at the leader's resolution, upsampled to the fused map `setup.fused_hw`."""
    return resize_labels(leader_labels(scene, setup), setup.fused_hw)


def follower_mosaic(scene, setup: CameraSetup) -> np.ndarray:
    """Every cell's follower ground truth pasted into the fused map `setup.fused_hw`."""
    mosaic = np.full(setup.fused_hw, IGNORE_INDEX, np.uint8)
    for cell in selection_cells(scene.hw, setup.grid):
        target = box_to_fused(cell, scene.hw, setup.fused_hw)
        patch = follower_labels(scene, cell, setup)
        mosaic[target.y0 : target.y1, target.x0 : target.x1] = resize_labels(
            patch, (target.height, target.width)
        )
    return mosaic


def _intersection_union(
    pred: np.ndarray, truth: np.ndarray, num_classes: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per-class (intersection, union) pixel counts `(C,)`, ignoring `IGNORE_INDEX` in `truth`."""
    valid = truth != IGNORE_INDEX
    p, t = pred[valid].astype(np.int64), truth[valid].astype(np.int64)
    p = np.where(p < num_classes, p, num_classes)
    confusion = np.bincount(t * (num_classes + 1) + p, minlength=num_classes * (num_classes + 1))
    confusion = confusion.reshape(num_classes, num_classes + 1)
    intersection = np.diag(confusion[:, :num_classes])
    union = confusion.sum(1) + np.bincount(p, minlength=num_classes + 1)[:num_classes] - intersection
    return intersection, union


def resolution_iou(scenes: Iterable, setup: CameraSetup) -> ResolutionIoU:
    """Per-class IoU of the leader round trip and of the follower mosaic, pooled over `scenes`."""
    names: tuple[str, ...] | None = None
    totals = None
    count = 0
    for scene in scenes:
        names = names or tuple(scene.class_names)
        c = len(names)
        truth = fused_ground_truth(scene, setup)
        parts = (
            *_intersection_union(leader_roundtrip(scene, setup), truth, c),
            *_intersection_union(follower_mosaic(scene, setup), truth, c),
        )
        totals = parts if totals is None else tuple(a + b for a, b in zip(totals, parts))
        count += 1
    if totals is None:
        raise ValueError("resolution_iou needs at least one scene")
    with np.errstate(invalid="ignore", divide="ignore"):
        leader = np.where(totals[1] > 0, totals[0] / totals[1], np.nan)
        follower = np.where(totals[3] > 0, totals[2] / totals[3], np.nan)
    return ResolutionIoU(names, leader, follower, count)


def format_table(result: ResolutionIoU) -> str:
    """A Markdown table: class, leader round-trip IoU, follower IoU, leader's loss (points)."""
    lines = [
        "| class | leader round trip IoU (%) | follower cell IoU (%) | loss (points) |",
        "| --- | ---: | ---: | ---: |",
    ]
    for name, lead, follow in zip(result.class_names, result.leader, result.follower):
        lines.append(f"| {name} | {100 * lead:.2f} | {100 * follow:.2f} | {100 * (follow - lead):.2f} |")
    lines.append(
        f"| mean | {100 * np.nanmean(result.leader):.2f} | {100 * np.nanmean(result.follower):.2f} | "
        f"{100 * np.nanmean(result.follower - result.leader):.2f} |"
    )
    return "\n".join(lines)
