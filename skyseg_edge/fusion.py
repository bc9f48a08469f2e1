"""Information fusion on the leader: refinements pasted into the upsampled coarse map.

The coarse result arrives here already on the fused grid (1200x800 for the paper's setting) as
the label and the probability of that label per pixel; each follower's refinement carries the
same two arrays for its box. Two methods (paper, section "Information Fusion"):

- `replacement`: inside a refined box the follower's labels replace the coarse ones;
- `probability`: per pixel, the label whose probability is higher wins (ties keep the coarse).

A box whose refinement is missing (follower absent, deadline passed) keeps the coarse result.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np

#: `FusedMap.source` value of pixels that kept the coarse result.
COARSE_SOURCE = -1


@dataclass(frozen=True)
class Refinement:
    """A follower's result for one box of the fused grid.

    box: (x0, y0, x1, y1) in fused-grid pixels, half-open.
    labels: (h, w) integer class labels; probabilities: (h, w) float32 probability of the label.
    The arrays may come at the follower's capture size; they are resized to the box.
    """

    box: tuple[int, int, int, int]
    labels: np.ndarray
    probabilities: np.ndarray


@dataclass(frozen=True)
class FusedMap:
    """labels (H, W) int16, probabilities (H, W) float32, source (H, W) int16: the refinement
    key a pixel came from, or COARSE_SOURCE."""

    labels: np.ndarray
    probabilities: np.ndarray
    source: np.ndarray


def _fit_to_box(refinement: Refinement) -> tuple[np.ndarray, np.ndarray]:
    """The refinement's arrays at the size of its box (nearest for labels, linear for probabilities)."""
    x0, y0, x1, y1 = refinement.box
    box_hw = (y1 - y0, x1 - x0)
    labels, probabilities = refinement.labels, refinement.probabilities
    if labels.shape != probabilities.shape:
        raise ValueError(f"refinement labels {labels.shape} and probabilities {probabilities.shape} differ")
    if labels.shape != box_hw:
        size_wh = (box_hw[1], box_hw[0])
        labels = cv2.resize(labels.astype(np.int16), size_wh, interpolation=cv2.INTER_NEAREST)
        probabilities = cv2.resize(probabilities.astype(np.float32), size_wh, interpolation=cv2.INTER_LINEAR)
    return labels, probabilities


def _paste_replacing(region: tuple[slice, slice], key: int, fused: FusedMap,
                     labels: np.ndarray, probabilities: np.ndarray) -> None:
    """`replacement`: inside the box the follower's labels replace the coarse ones."""
    fused.labels[region] = labels
    fused.probabilities[region] = probabilities
    fused.source[region] = key


def _paste_more_probable(region: tuple[slice, slice], key: int, fused: FusedMap,
                         labels: np.ndarray, probabilities: np.ndarray) -> None:
    """`probability`: per pixel the more probable label wins; a tie keeps what is there."""
    wins = probabilities > fused.probabilities[region]
    np.copyto(fused.labels[region], labels, where=wins)
    np.copyto(fused.probabilities[region], probabilities, where=wins)
    np.copyto(fused.source[region], np.int16(key), where=wins)


#: The fusion methods by name (module docstring): how one fitted refinement enters the map.
FUSION_REGISTRY: dict[str, Callable[[tuple[slice, slice], int, FusedMap, np.ndarray, np.ndarray], None]] = {
    "replacement": _paste_replacing,
    "probability": _paste_more_probable,
}
FUSION_METHODS = tuple(FUSION_REGISTRY)


def fuse_refinements(
    coarse_labels: np.ndarray,
    coarse_probabilities: np.ndarray,
    refinements: Mapping[int, Refinement],
    method: str = "probability",
) -> FusedMap:
    """Fuse refinements (keyed by cell index) into the coarse map; inputs are not modified.

    coarse_labels: (H, W) integers; coarse_probabilities: (H, W) float32, both on the fused grid.
    """
    if method not in FUSION_REGISTRY:
        raise ValueError(f"unknown fusion method {method!r}; valid: {', '.join(FUSION_METHODS)}")
    paste = FUSION_REGISTRY[method]
    if coarse_labels.shape != coarse_probabilities.shape:
        raise ValueError(f"coarse labels {coarse_labels.shape} and probabilities {coarse_probabilities.shape} differ")
    height, width = coarse_labels.shape
    fused = FusedMap(labels=coarse_labels.astype(np.int16, copy=True),
                     probabilities=coarse_probabilities.astype(np.float32, copy=True),
                     source=np.full((height, width), COARSE_SOURCE, dtype=np.int16))
    for key, refinement in refinements.items():
        x0, y0, x1, y1 = refinement.box
        if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
            raise ValueError(f"refinement box {refinement.box} lies outside the {width}x{height} fused map")
        refined_labels, refined_probabilities = _fit_to_box(refinement)
        paste((slice(y0, y1), slice(x0, x1)), key, fused, refined_labels, refined_probabilities)
    return fused
