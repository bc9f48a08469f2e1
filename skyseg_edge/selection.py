"""Patch selection on the leader: which cells of the selection grid the followers refine.

The paper's attention-based selection (section "Attention-Based Image Patch Selection"):

1. every Transformer block's attention map becomes one score per query token on its stage grid
   (`token_scores`, see below for how);
2. channel-level merge: the two blocks of a stage are averaged;
3. patch-level merge: the first three stage maps are average-pooled to the last stage's grid;
4. weighted sum with w = (0.1, 0.2, 0.3, 0.4);
5. average pooling to the selection grid (2x2 by default) and the top-k cells, k = the number of
   followers available.

Average pooling here is area pooling (`area_pool`): each output cell is the mean of the input
tokens weighted by how much of the cell they cover. It equals the paper's 8x8 / 4x4 / 2x2
windows where grids divide evenly, and stays exact where they do not (at 600x400 the stage grids
are 100x150, 50x75, 25x38 and 13x19, which do not).

Per-token scores. A block's attention `A` has shape (heads, queries, keys): row q is the
distribution over keys that query token q attends to. We score a token by the normalised
collision (Renyi-2) entropy of its row, averaged over heads: `-log(sum_k A[h, q, k]^2) / log(keys)`,
in [0, 1]. A token whose attention spreads over the whole image is one the model cannot explain
from a compact neighbourhood of similar tokens: mixed content, small objects and boundaries.
The collision entropy orders rows like the Shannon entropy does for the peaked rows that matter
here and costs a square and a sum instead of a logarithm per weight: over the 12.8 M weights of
SegFormer-B1 at 600x400 it took 2.2 ms against 15.5 ms for the Shannon form (2 threads, this
project's development machine). Two alternatives are implemented for
the comparison in the evaluation (`--token-score`): `peak` (one minus the largest weight of the
row) and `received` (how much attention the token receives as a key, mapped to the query grid).
docs/algorithms.md gives the measured comparison that chose the default.

The comparison selectors of the paper and of SparseRefine share one interface:
`cell_scores(selector, ...) -> (rows, cols)` and `top_k_cells(scores, k)`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from skyseg_edge.data.classes import IGNORE_INDEX
from skyseg_edge.metrics import class_unions, confusion_matrix, iou_per_class

#: Stage weights w1..w4 of the paper's weighted sum (Table "Impact of Weighting Factors").
PAPER_STAGE_WEIGHTS = (0.1, 0.2, 0.3, 0.4)

TOKEN_SCORES = ("entropy", "peak", "received")
DEFAULT_TOKEN_SCORE = "entropy"


@dataclass(frozen=True)
class SelectedCell:
    """One cell of the selection grid chosen for refinement."""

    row: int
    col: int
    score: float

    def index(self, grid: tuple[int, int]) -> int:
        """Row-major cell index on a (rows, cols) grid."""
        return self.row * grid[1] + self.col


def _area_weights(n_in: int, n_out: int) -> np.ndarray:
    """Row-stochastic (n_out, n_in) matrix: input interval i covers [i, i+1) / n_in of the axis,
    output interval o covers [o, o+1) / n_out; weight = overlap length, rows normalised."""
    edges_in = np.arange(n_in + 1) / n_in
    edges_out = np.arange(n_out + 1) / n_out
    lo = np.maximum(edges_out[:-1, None], edges_in[None, :-1])
    hi = np.minimum(edges_out[1:, None], edges_in[None, 1:])
    overlap = np.clip(hi - lo, 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True)


def area_pool(values: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """Average-pool a (h, w) map to (out_h, out_w) by covered area; any sizes, also upsampling."""
    if values.ndim != 2:
        raise ValueError(f"area_pool expects a 2-D map, got shape {values.shape}")
    rows = _area_weights(values.shape[0], out_hw[0])
    cols = _area_weights(values.shape[1], out_hw[1])
    return rows @ values.astype(np.float64) @ cols.T


def token_scores(attention: torch.Tensor, stage_hw: tuple[int, int], method: str = DEFAULT_TOKEN_SCORE) -> np.ndarray:
    """One score per query token of one block, on the stage grid.

    attention: (heads, queries, keys) softmax probabilities, queries = stage_h * stage_w
    (a torch tensor or a numpy array).
    Returns (stage_h, stage_w) float64.
    """
    attention = torch.as_tensor(attention)
    heads, queries, keys = attention.shape
    h, w = stage_hw
    if queries != h * w:
        raise ValueError(f"attention has {queries} queries, stage grid {h}x{w} has {h * w} tokens")
    if method == "entropy":
        if keys == 1:
            return np.zeros((h, w))
        collision = attention.square().sum(dim=-1).clamp_min(1.0 / keys)
        per_query = (-torch.log(collision) / math.log(keys)).mean(dim=0)
        return per_query.double().numpy().reshape(h, w)
    if method == "peak":
        return (1.0 - attention.amax(dim=-1)).mean(dim=0).double().numpy().reshape(h, w)
    if method == "received":
        received = attention.mean(dim=(0, 1)).double().numpy()
        on_queries = area_pool(received.reshape(_key_grid(keys, stage_hw)), stage_hw)
        return on_queries / max(on_queries.max(), 1e-12)
    raise ValueError(f"unknown token score {method!r}; valid: {', '.join(TOKEN_SCORES)}")


def _key_grid(keys: int, stage_hw: tuple[int, int]) -> tuple[int, int]:
    """The spatially reduced key grid of a stage: the sequence-reduction conv with kernel = stride
    = sr floors the grid, so try the reduction ratios SegFormer uses."""
    h, w = stage_hw
    for sr in (1, 2, 4, 8, 16, 32):
        if (h // sr) * (w // sr) == keys:
            return h // sr, w // sr
    raise ValueError(f"cannot place {keys} keys on a reduced grid of {h}x{w}")


def attention_map(
    attentions: Sequence[np.ndarray],
    stage_hw: Sequence[tuple[int, int]],
    weights: Sequence[float] = PAPER_STAGE_WEIGHTS,
    token_score: str = DEFAULT_TOKEN_SCORE,
) -> np.ndarray:
    """The fused attention map A_fuse on the last stage's grid.

    attentions: per block, (heads, queries, keys) for one image, blocks in stage order.
    stage_hw: the (h, w) token grid of each stage. The blocks are split evenly over the stages.
    """
    stages = len(stage_hw)
    if len(weights) != stages:
        raise ValueError(f"{len(weights)} stage weights for {stages} stages")
    if len(attentions) % stages:
        raise ValueError(f"{len(attentions)} attention maps do not split over {stages} stages")
    per_stage = len(attentions) // stages
    last_hw = tuple(stage_hw[-1])
    fused = np.zeros(last_hw)
    for stage, (hw, weight) in enumerate(zip(stage_hw, weights)):
        blocks = attentions[stage * per_stage : (stage + 1) * per_stage]
        channel_merged = np.mean([token_scores(a, tuple(hw), token_score) for a in blocks], axis=0)
        fused += weight * area_pool(channel_merged, last_hw)
    return fused


def attention_cell_scores(
    attentions: Sequence[np.ndarray],
    stage_hw: Sequence[tuple[int, int]],
    grid: tuple[int, int],
    weights: Sequence[float] = PAPER_STAGE_WEIGHTS,
    token_score: str = DEFAULT_TOKEN_SCORE,
) -> np.ndarray:
    """A_final: the fused attention map pooled to the selection grid, (rows, cols)."""
    return area_pool(attention_map(attentions, stage_hw, weights, token_score), grid)


def entropy_cell_scores(probabilities: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """SparseRefine-style: mean entropy of the coarse class distribution per cell.

    probabilities: (classes, H, W), summing to 1 over classes.
    """
    p = np.clip(probabilities.astype(np.float64), 1e-12, 1.0)
    entropy = -(probabilities * np.log(p)).sum(axis=0)
    return area_pool(entropy, grid)


def oracle_cell_scores(coarse_labels: np.ndarray, ground_truth: np.ndarray, grid: tuple[int, int],
                       ignore_index: int = IGNORE_INDEX) -> np.ndarray:
    """Evaluation only: per cell, the mIoU its wrong coarse pixels cost the frame.

    Putting right one pixel of true class t labelled p raises IoU_t by 1 / U_t (one more pixel
    in the intersection) and IoU_p by IoU_p / U_p (one fewer in the union, to first order), with
    I and U from the frame's own confusion of coarse labels against the ground truth; a cell
    scores the sum over its wrong pixels, so the oracle picks the cells where a perfect follower
    would win the most mIoU, not merely the most pixels (a wrong car pixel weighs more than a
    wrong field pixel). Ignored pixels cost nothing.
    """
    if coarse_labels.shape != ground_truth.shape:
        raise ValueError(f"coarse labels {coarse_labels.shape} and ground truth {ground_truth.shape} differ")
    valid = ground_truth != ignore_index
    classes = int(max(ground_truth[valid].max(initial=0), coarse_labels[valid].max(initial=0))) + 1
    confusion = confusion_matrix(coarse_labels, np.where(valid, ground_truth, IGNORE_INDEX), classes)
    union = class_unions(confusion)
    with np.errstate(divide="ignore", invalid="ignore"):
        gain_truth = np.where(union > 0, 1.0 / union, 0.0)
        gain_label = np.where(union > 0, np.nan_to_num(iou_per_class(confusion)) / union, 0.0)
    cost = np.zeros(ground_truth.shape, dtype=np.float64)
    wrong = valid & (coarse_labels != ground_truth)
    cost[wrong] = gain_truth[ground_truth[wrong]] + gain_label[coarse_labels[wrong]]
    return area_pool(cost, grid)


def order_cell_scores(grid: tuple[int, int], reverse: bool = False) -> np.ndarray:
    """Row-major order (first cell highest) or its reverse."""
    order = np.arange(grid[0] * grid[1], dtype=np.float64)
    scores = order if reverse else -order
    return scores.reshape(grid)


def random_cell_scores(grid: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    return rng.random(grid)


def top_k_cells(scores: np.ndarray, k: int) -> list[SelectedCell]:
    """The k highest-scoring cells, best first; ties go to the lower row-major index."""
    rows, cols = scores.shape
    if not 0 <= k <= rows * cols:
        raise ValueError(f"cannot select {k} cells from a {rows}x{cols} grid")
    flat = scores.reshape(-1)
    order = np.lexsort((np.arange(flat.size), -flat))[:k]
    return [SelectedCell(row=int(i // cols), col=int(i % cols), score=float(flat[i])) for i in order]


@dataclass(frozen=True)
class Selector:
    """One way of scoring the selection cells.

    score(grid, **inputs) -> (rows, cols); `needs` names the inputs of `cell_scores` it reads,
    with what to say when one is missing.
    """

    score: Callable[..., np.ndarray]
    needs: dict[str, str]

    @property
    def uses_attention(self) -> bool:
        """Whether the leader must return its attention maps for this selector."""
        return "attentions" in self.needs

    @property
    def uses_probabilities(self) -> bool:
        """Whether the leader must hand over its full coarse class distribution."""
        return "probabilities" in self.needs


#: The selectors by name: the paper's attention-based one and its comparison selectors.
SELECTOR_REGISTRY: dict[str, Selector] = {
    "attention": Selector(
        lambda grid, attentions, stage_hw, weights, token_score: attention_cell_scores(
            attentions, stage_hw, grid, weights, token_score),
        {"attentions": "the leader's attention maps", "stage_hw": "the leader's attention maps",
         "weights": "stage weights", "token_score": "a token score"}),
    "random": Selector(lambda grid, rng: random_cell_scores(grid, rng), {"rng": "a seeded numpy Generator"}),
    "order": Selector(lambda grid: order_cell_scores(grid), {}),
    "reverse": Selector(lambda grid: order_cell_scores(grid, reverse=True), {}),
    "entropy": Selector(lambda grid, probabilities: entropy_cell_scores(probabilities, grid),
                        {"probabilities": "the coarse probabilities"}),
    "oracle": Selector(lambda grid, coarse_labels, ground_truth: oracle_cell_scores(coarse_labels, ground_truth, grid),
                       {"coarse_labels": "the coarse labels and the ground truth (evaluation only)",
                        "ground_truth": "the coarse labels and the ground truth (evaluation only)"}),
}
SELECTORS = tuple(SELECTOR_REGISTRY)


def selector(name: str) -> Selector:
    """The registered selector `name`; a ValueError naming the valid ones otherwise."""
    try:
        return SELECTOR_REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown selector {name!r}; valid: {', '.join(SELECTORS)}") from None


def cell_scores(
    name: str,
    grid: tuple[int, int],
    *,
    attentions: Sequence[np.ndarray] | None = None,
    stage_hw: Sequence[tuple[int, int]] | None = None,
    weights: Sequence[float] = PAPER_STAGE_WEIGHTS,
    token_score: str = DEFAULT_TOKEN_SCORE,
    probabilities: np.ndarray | None = None,
    coarse_labels: np.ndarray | None = None,
    ground_truth: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Scores (rows, cols) of every selection cell under selector `name`, which reads only the
    inputs it needs: attentions (per block (heads, queries, keys)) with their stage_hw, weights
    and token_score; probabilities (classes, H, W); coarse_labels and ground_truth (H, W); rng."""
    chosen = selector(name)
    given = {"attentions": attentions, "stage_hw": stage_hw, "weights": weights, "token_score": token_score,
             "probabilities": probabilities, "coarse_labels": coarse_labels, "ground_truth": ground_truth, "rng": rng}
    for needed, what in chosen.needs.items():
        if given[needed] is None:
            raise ValueError(f"the {name} selector needs {what}")
    return chosen.score(grid, **{needed: given[needed] for needed in chosen.needs})
