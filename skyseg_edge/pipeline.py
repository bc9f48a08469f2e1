"""The one in-process frame step, used unchanged by the swarm nodes and by the evaluator.

    leader_step   : leader capture -> coarse result on the fused grid, attention, selected cells
    follower_step : capture of one cell -> refinement (labels + probabilities) + BN stats to share
    fuse          : coarse result + refinements -> the fused high-resolution map

Who refines what: the selected cells, best first, go to the live followers in ascending id
order (`assign_cells`). The nodes and the evaluator both call it, so both compute the same thing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import torch
from torch.nn import functional as F

from skyseg_edge.adapt import (
    BnStatistics,
    CrossDeviceBnAdaptation,
    LnAdaptation,
    adapt_batch_norms,
    adapt_layer_norms,
)
from skyseg_edge.adapt.source_stats import DEFAULT_ALPHA
from skyseg_edge.fusion import FusedMap, Refinement, fuse_refinements
from skyseg_edge.models import Checkpoint, family, image_to_tensor
from skyseg_edge.selection import (
    DEFAULT_TOKEN_SCORE,
    PAPER_STAGE_WEIGHTS,
    SelectedCell,
    cell_scores,
    top_k_cells,
)


@dataclass(frozen=True)
class SelectionConfig:
    """How the leader chooses cells."""

    selector: str = "attention"
    stage_weights: tuple[float, ...] = PAPER_STAGE_WEIGHTS
    token_score: str = DEFAULT_TOKEN_SCORE


def _elapsed_ms(start: float) -> float:
    return (time.perf_counter() - start) * 1000.0


def probabilities_and_labels(logits: torch.Tensor, out_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Logits (1, C, h, w) -> labels int16 (H, W) and their probability float32 (H, W) at out_hw.

    The logits are bilinearly upsampled, then soft-maxed; the probability of the arg-max label
    is 1 / sum_c exp(l_c - l_max), which spares a full soft-max of the upsampled map.
    """
    upsampled = F.interpolate(logits.float(), size=out_hw, mode="bilinear", align_corners=False)[0]
    top, labels = upsampled.max(dim=0)
    denominator = torch.exp(upsampled - top.unsqueeze(0)).sum(dim=0)
    return labels.to(torch.int16).numpy(), (1.0 / denominator).numpy().astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Leader


class LeaderModel:
    """The leader's SegFormer with optional LN adaptation."""

    def __init__(self, checkpoint: Checkpoint, *, adapt: bool = True, alpha: float = DEFAULT_ALPHA):
        if family(checkpoint.model_name) != "segformer":
            raise ValueError(f"the leader needs a SegFormer (its attention selects patches), got {checkpoint.model_name}")
        self.checkpoint = checkpoint
        self.model = checkpoint.model.eval()
        self.ln: LnAdaptation | None = adapt_layer_norms(self.model, checkpoint.norm_stats, alpha) if adapt else None

    @property
    def num_classes(self) -> int:
        return self.checkpoint.num_classes


@dataclass
class LeaderOutput:
    """The coarse result of one frame.

    coarse_labels int16 (H, W) and coarse_probabilities float32 (H, W) on the fused grid;
    cell_scores (rows, cols); cells: the top-k cells, best first; timings in wall ms.
    """

    coarse_labels: np.ndarray
    coarse_probabilities: np.ndarray
    cell_scores: np.ndarray
    cells: list[SelectedCell]
    timings_ms: dict[str, float] = field(default_factory=dict)


def leader_step(
    leader: LeaderModel,
    image: np.ndarray,
    *,
    fused_hw: tuple[int, int],
    grid: tuple[int, int],
    k: int,
    selection: SelectionConfig = SelectionConfig(),
    rng: np.random.Generator | None = None,
    ground_truth: np.ndarray | None = None,
) -> LeaderOutput:
    """Segment the leader's capture (H_L, W_L, 3) and choose k cells of the grid.

    ground_truth (fused_hw) is only needed by the oracle selector (evaluation only).
    """
    timings: dict[str, float] = {}
    start = time.perf_counter()
    wants_attention = selection.selector == "attention"
    with torch.inference_mode():
        output = leader.model(image_to_tensor(image), output_attentions=wants_attention)
    timings["leader_inference_ms"] = _elapsed_ms(start)

    start = time.perf_counter()
    coarse_labels, coarse_probabilities = probabilities_and_labels(output.logits, fused_hw)
    timings["upsample_ms"] = _elapsed_ms(start)

    start = time.perf_counter()
    scores = cell_scores(
        selection.selector,
        grid,
        attentions=[a[0] for a in output.attentions] if wants_attention else None,
        stage_hw=output.stage_hw,
        weights=selection.stage_weights,
        token_score=selection.token_score,
        probabilities=torch.softmax(output.logits[0].float(), dim=0).numpy() if selection.selector == "entropy" else None,
        coarse_labels=coarse_labels,
        ground_truth=ground_truth,
        rng=rng,
    )
    cells = top_k_cells(scores, k)
    timings["selection_ms"] = _elapsed_ms(start)
    return LeaderOutput(coarse_labels, coarse_probabilities, scores, cells, timings)


def assign_cells(cells: Sequence[SelectedCell], follower_ids: Sequence[int]) -> dict[int, SelectedCell]:
    """Best cell to the lowest follower id, and so on; extra followers get nothing."""
    return dict(zip(sorted(follower_ids), cells))


# ---------------------------------------------------------------------------------------------
# Follower


class FollowerModel:
    """A follower's segmentation model with its adaptation.

    DeepLabv3+ adapts with cross-device robust BN (peers' statistics enter through
    `follower_step(peers=...)`); a SegFormer follower (the paper's Seg_* variants) adapts its
    LayerNorms locally.
    """

    def __init__(self, checkpoint: Checkpoint, *, adapt: bool = True, alpha: float = DEFAULT_ALPHA):
        self.checkpoint = checkpoint
        self.model = checkpoint.model.eval()
        self.bn: CrossDeviceBnAdaptation | None = None
        self.ln: LnAdaptation | None = None
        if adapt and family(checkpoint.model_name) == "deeplab":
            self.bn = adapt_batch_norms(self.model, checkpoint.norm_stats, alpha)
        elif adapt:
            self.ln = adapt_layer_norms(self.model, checkpoint.norm_stats, alpha)

    @property
    def num_classes(self) -> int:
        return self.checkpoint.num_classes

    @property
    def shares_statistics(self) -> bool:
        return self.bn is not None


@dataclass
class FollowerOutput:
    """labels int16 (h, w), probabilities float32 (h, w) at the capture size; statistics: this
    frame's BN statistics to share (None without cross-device BN adaptation)."""

    labels: np.ndarray
    probabilities: np.ndarray
    statistics: BnStatistics | None
    timings_ms: dict[str, float] = field(default_factory=dict)


def follower_step(follower: FollowerModel, image: np.ndarray, *, peers: Sequence[BnStatistics] = ()) -> FollowerOutput:
    """Segment a follower's capture (H_F, W_F, 3) with the peers' statistics of earlier frames."""
    timings: dict[str, float] = {}
    start = time.perf_counter()
    if follower.bn is not None:
        follower.bn.use_peer_statistics(peers)
    with torch.inference_mode():
        output = follower.model(image_to_tensor(image))
    timings["follower_inference_ms"] = _elapsed_ms(start)
    start = time.perf_counter()
    labels, probabilities = probabilities_and_labels(output.logits, image.shape[:2])
    statistics = follower.bn.local_statistics() if follower.bn is not None else None
    timings["follower_postprocess_ms"] = _elapsed_ms(start)
    return FollowerOutput(labels, probabilities, statistics, timings)


# ---------------------------------------------------------------------------------------------
# Fusion


def fuse(
    leader_output: LeaderOutput,
    refinements: Mapping[int, tuple[np.ndarray, np.ndarray]],
    fused_boxes: Sequence,
    method: str = "probability",
) -> FusedMap:
    """Fuse refinements {cell index: (labels, probabilities)} into the leader's coarse map.

    fused_boxes: every cell's box on the fused grid (objects with x0, y0, x1, y1), row-major.
    Cells without a refinement keep the coarse result.
    """
    pasted = {
        index: Refinement(
            box=(fused_boxes[index].x0, fused_boxes[index].y0, fused_boxes[index].x1, fused_boxes[index].y1),
            labels=labels,
            probabilities=probabilities,
        )
        for index, (labels, probabilities) in refinements.items()
    }
    return fuse_refinements(leader_output.coarse_labels, leader_output.coarse_probabilities, pasted, method)
