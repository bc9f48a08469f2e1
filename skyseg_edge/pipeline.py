"""The one frame step: the only code that knows the order of a frame.

    leader_forward  : leader capture -> coarse result on the fused grid (+ attention maps)
    select_cells    : a forward pass -> scores of the grid cells and the top-k cells
    leader_step     : the two together, as the leader node runs them
    assign_cells    : the selected cells, best first, to the live followers in ascending id order
    follower_step   : capture of one cell -> refinement (labels + probabilities) + BN stats to share
    FollowerTeam    : followers in one process, each stepped with its peers' statistics of earlier
                      frames, then sharing its own (the rule below)
    fuse_frame      : coarse result + the followers' refinements (as the result wire carries
                      them, `protocol.received_maps`) -> the fused high-resolution map

The leader and follower nodes run these steps across processes; the evaluator runs them for
many configurations at once, sharing a leader forward pass between runs (`select_cells` on one
`leader_forward`); the in-process reference swarm of the tests is `leader_step` +
`refine_and_fuse`. None of them restates a step.

Peer-statistics timing (the rule the follower processes follow too): a follower computes frame t
with, from each peer, that peer's newest statistics of a frame before t, and no older than
`max_age_frames`; the statistics of frame t are shared after frame t's result.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch.nn import functional as F

from skyseg_edge.adapt import (
    BnStatistics,
    CrossDeviceBnAdaptation,
    LnAdaptation,
    PeerStatsBank,
    adapt_batch_norms,
    adapt_layer_norms,
)
from skyseg_edge.adapt.gate import BnGate
from skyseg_edge.adapt.source_stats import DEFAULT_ALPHA
from skyseg_edge.adapt.star import enter_aggregate, mean_of_others
from skyseg_edge.config import (
    ALL_TO_ALL,
    DEFAULT_BN_AGGREGATION,
    DEFAULT_LN_FORM,
    STAR,
    MissionConfig,
    check_bn_topology,
)
from skyseg_edge.data import Box
from skyseg_edge.fusion import FusedMap, Refinement, fuse_refinements
from skyseg_edge.models import Checkpoint, SegmentationOutput, family, image_to_tensor
from skyseg_edge.protocol import PAPER_WIRE, received_maps
from skyseg_edge.selection import (
    DEFAULT_TOKEN_SCORE,
    PAPER_STAGE_WEIGHTS,
    SelectedCell,
    cell_scores,
    selector,
    top_k_cells,
)

#: How old peer statistics may be, in frames (the swarm's rule, module docstring).
MAX_PEER_AGE_FRAMES = 1


@dataclass(frozen=True)
class SelectionConfig:
    """How the leader chooses cells."""

    selector: str = "attention"
    stage_weights: tuple[float, ...] = PAPER_STAGE_WEIGHTS
    token_score: str = DEFAULT_TOKEN_SCORE

    @classmethod
    def of_mission(cls, config: MissionConfig) -> SelectionConfig:
        return cls(config.selector, tuple(config.stage_weights), config.token_score)

    @property
    def uses_attention(self) -> bool:
        """Whether the selector reads the attention maps (the forward pass must return them)."""
        return selector(self.selector).uses_attention


def selection_rng(seed: int, frame_id: int) -> np.random.Generator:
    """The random selector's generator for one frame: the same in every process that selects."""
    return np.random.default_rng([seed, frame_id, 0x5E1EC7])


def _elapsed_ms(start: float) -> float:
    return (time.perf_counter() - start) * 1000.0


def _finish(device: torch.device) -> None:
    """Wait for what was queued on a GPU, so the inference's wall time is its own (a CPU runs it
    at once)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def probabilities_and_labels(logits: torch.Tensor, out_hw: tuple[int, int], *,
                             temperature: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Logits (1, C, h, w) -> labels int16 (H, W) and their probability float32 (H, W) at out_hw.

    The logits are bilinearly upsampled, then soft-maxed at the checkpoint's `temperature` T;
    the probability of the arg-max label is 1 / sum_c exp((l_c - l_max) / T), which spares a full
    soft-max of the upsampled map. T does not change the labels.
    """
    upsampled = F.interpolate(logits.float(), size=out_hw, mode="bilinear", align_corners=False)[0]
    top, labels = upsampled.max(dim=0)
    shifted = upsampled - top.unsqueeze(0)
    denominator = torch.exp(shifted if temperature == 1.0 else shifted / temperature).sum(dim=0)
    return labels.to(torch.int16).cpu().numpy(), (1.0 / denominator).cpu().numpy().astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Leader


class LeaderModel:
    """The leader's SegFormer with optional LN adaptation (in `ln_form`, `config.LN_FORMS`), on
    `device` (a torch device; its inputs go there, its results come back to the CPU)."""

    def __init__(self, checkpoint: Checkpoint, *, adapt: bool = True, alpha: float = DEFAULT_ALPHA,
                 ln_form: str = DEFAULT_LN_FORM, device: str | torch.device = "cpu"):
        if family(checkpoint.model_name) != "segformer":
            raise ValueError(f"the leader needs a SegFormer (its attention selects patches), got {checkpoint.model_name}")
        self.checkpoint = checkpoint
        self.model = checkpoint.model.eval()
        self.ln: LnAdaptation | None = (adapt_layer_norms(self.model, checkpoint.norm_stats, alpha, form=ln_form)
                                        if adapt else None)
        self.device = torch.device(device)
        self.model.to(self.device)  # after the adaptive layers are in, so their statistics move too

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


@dataclass
class LeaderForward:
    """One leader forward pass: the model's output and its coarse maps on the fused grid,
    coarse_labels int16 (H, W) and coarse_probabilities float32 (H, W); wall ms of each part."""

    output: SegmentationOutput
    coarse_labels: np.ndarray
    coarse_probabilities: np.ndarray
    inference_wall_ms: float
    upsample_wall_ms: float


def leader_forward(leader: LeaderModel, image: np.ndarray, *, fused_hw: tuple[int, int],
                   attention: bool) -> LeaderForward:
    """Segment the leader's capture (H_L, W_L, 3); with `attention` the attention maps too.

    SegFormer's attention with explicit softmax (needed to return the maps) and the fused kernel
    it uses otherwise differ in the last bits, so a selector that does not read the maps gets a
    forward pass without them.
    """
    start = time.perf_counter()
    with torch.inference_mode():
        output = leader.model(image_to_tensor(image).to(leader.device), output_attentions=attention)
    _finish(leader.device)
    inference_wall_ms = _elapsed_ms(start)
    start = time.perf_counter()
    coarse_labels, coarse_probabilities = probabilities_and_labels(output.logits, fused_hw,
                                                                   temperature=leader.checkpoint.temperature)
    output = _on_cpu(output)  # for the selectors (numpy); no copy when it is there already
    return LeaderForward(output, coarse_labels, coarse_probabilities, inference_wall_ms, _elapsed_ms(start))


def _on_cpu(output: SegmentationOutput) -> SegmentationOutput:
    attentions = None if output.attentions is None else tuple(a.cpu() for a in output.attentions)
    return replace(output, logits=output.logits.cpu(), attentions=attentions)


def select_cells(
    forward: LeaderForward,
    *,
    grid: tuple[int, int],
    k: int,
    selection: SelectionConfig = SelectionConfig(),
    rng: np.random.Generator | None = None,
    ground_truth: np.ndarray | None = None,
) -> LeaderOutput:
    """Choose k cells of the grid on one forward pass.

    ground_truth (fused_hw) is only needed by the oracle selector (evaluation only).
    """
    start = time.perf_counter()
    chosen = selector(selection.selector)
    if chosen.uses_attention and forward.output.attentions is None:
        raise ValueError("the attention selector needs a leader forward pass that computes attention maps")
    scores = cell_scores(
        selection.selector,
        grid,
        attentions=[a[0] for a in forward.output.attentions] if chosen.uses_attention else None,
        stage_hw=forward.output.stage_hw,
        weights=selection.stage_weights,
        token_score=selection.token_score,
        probabilities=(torch.softmax(forward.output.logits[0].float(), dim=0).numpy()
                       if chosen.uses_probabilities else None),
        coarse_labels=forward.coarse_labels,
        ground_truth=ground_truth,
        rng=rng,
    )
    cells = top_k_cells(scores, k)
    timings = {"leader_inference_ms": forward.inference_wall_ms, "upsample_ms": forward.upsample_wall_ms,
               "selection_ms": _elapsed_ms(start)}
    return LeaderOutput(forward.coarse_labels, forward.coarse_probabilities, scores, cells, timings)


def leader_step(leader: LeaderModel, image: np.ndarray, *, fused_hw: tuple[int, int],
                selection: SelectionConfig = SelectionConfig(), **choice) -> LeaderOutput:
    """Segment the leader's capture (H_L, W_L, 3) and choose cells: `leader_forward` with the
    attention maps the selector needs, then `select_cells` (choice: its grid, k, rng, ground_truth)."""
    forward = leader_forward(leader, image, fused_hw=fused_hw, attention=selection.uses_attention)
    return select_cells(forward, selection=selection, **choice)


def assign_cells(cells: Sequence[SelectedCell], follower_ids: Sequence[int]) -> dict[int, SelectedCell]:
    """Best cell to the lowest follower id, and so on; extra followers get nothing."""
    return dict(zip(sorted(follower_ids), cells))


# ---------------------------------------------------------------------------------------------
# Follower


class FollowerModel:
    """A follower's segmentation model with its adaptation.

    DeepLabv3+ adapts with cross-device robust BN (peers' statistics enter through
    `follower_step(peers=...)`, combined with its own by `bn_aggregation`, `config.BN_AGGREGATIONS`);
    a SegFormer follower (the paper's Seg_* variants) adapts its LayerNorms locally.
    """

    def __init__(self, checkpoint: Checkpoint, *, adapt: bool = True, alpha: float = DEFAULT_ALPHA,
                 bn_aggregation: str = DEFAULT_BN_AGGREGATION, device: str | torch.device = "cpu"):
        self.checkpoint = checkpoint
        self.model = checkpoint.model.eval()
        self.bn: CrossDeviceBnAdaptation | None = None
        self.ln: LnAdaptation | None = None
        if adapt and family(checkpoint.model_name) == "deeplab":
            self.bn = adapt_batch_norms(self.model, checkpoint.norm_stats, alpha, bn_aggregation)
        elif adapt:
            self.ln = adapt_layer_norms(self.model, checkpoint.norm_stats, alpha)
        self.device = torch.device(device)
        self.model.to(self.device)  # as the leader's: after the adaptive layers are in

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
        output = follower.model(image_to_tensor(image).to(follower.device))
    _finish(follower.device)
    timings["follower_inference_ms"] = _elapsed_ms(start)
    start = time.perf_counter()
    labels, probabilities = probabilities_and_labels(output.logits, image.shape[:2],
                                                     temperature=follower.checkpoint.temperature)
    statistics = follower.bn.local_statistics() if follower.bn is not None else None
    timings["follower_postprocess_ms"] = _elapsed_ms(start)
    return FollowerOutput(labels, probabilities, statistics, timings)


# ---------------------------------------------------------------------------------------------
# Followers in one process


class FollowerTeam:
    """Followers {id: model} in one process with their banks of peer statistics.

    `refine` steps each assigned follower with its peers' statistics of earlier frames, then
    shares every participant's statistics of this frame with every other participant: directly
    (`topology` all-to-all, the paper's) or through the leader (star: `adapt.star`).

    tamper: {follower id: what it shares in place of its statistics} for a faulty follower (the
    evaluator's byzantine runs); its own adaptation and refinement stay its own.
    gate: what is shared is screened with the BN gate (`adapt.gate`, a node's `--bn-gate`): by
    each receiver in all-to-all, once by the leader in the star; `refused` counts what the gates
    refused, by reason.
    share: the followers exchange their statistics (the paper's); False: each adapts alone.
    """

    def __init__(self, followers: Mapping[int, FollowerModel], *, max_age_frames: int = MAX_PEER_AGE_FRAMES,
                 tamper: Mapping[int, Callable[[BnStatistics], BnStatistics]] | None = None, gate: bool = False,
                 share: bool = True, topology: str = ALL_TO_ALL):
        self.topology = check_bn_topology(topology)
        self.followers = dict(sorted(followers.items()))
        self.banks = {follower_id: PeerStatsBank(max_age_frames) for follower_id in self.followers}
        self.tamper = dict(tamper or {})
        adapting = {follower_id: follower.bn for follower_id, follower in self.followers.items()
                    if gate and follower.bn is not None}
        #: Each receiver's gate in all-to-all; the leader's one in the star (every follower flies
        #: the same checkpoint).
        self.gates = {follower_id: BnGate.of_adaptation(bn) for follower_id, bn in adapting.items()
                      if topology == ALL_TO_ALL}
        self.hub_gate = BnGate.of_adaptation(next(iter(adapting.values()))) if adapting and topology == STAR else None
        self.refused: collections.Counter[str] = collections.Counter()
        self.share = share

    def refine(self, frame_id: int, images: Mapping[int, np.ndarray]) -> dict[int, FollowerOutput]:
        """images: {follower id: its capture of the cell it was assigned}, in assignment order."""
        outputs: dict[int, FollowerOutput] = {}
        for follower_id, image in images.items():
            peers = [stats for _, stats in self.banks[follower_id].for_frame(frame_id)]
            outputs[follower_id] = follower_step(self.followers[follower_id], image, peers=peers)
        if self.share:
            shared = {sender: self.tamper[sender](output.statistics) if sender in self.tamper else output.statistics
                      for sender, output in outputs.items() if output.statistics is not None}
            (self._share_through_leader if self.topology == STAR else self._share_all_to_all)(frame_id, shared)
        return outputs

    def _admitted(self, gate: BnGate | None, sender: int, frame_id: int, shared: BnStatistics) -> bool:
        reason = gate and gate.screen(sender, frame_id, shared.means, shared.variances)
        if reason:
            self.refused[reason] += 1
        return not reason

    def _share_all_to_all(self, frame_id: int, shared: Mapping[int, BnStatistics]) -> None:
        for sender, statistics in shared.items():
            for receiver in shared:
                if receiver != sender and self._admitted(self.gates.get(receiver), sender, frame_id, statistics):
                    self.banks[receiver].put(sender, frame_id, statistics)

    def _share_through_leader(self, frame_id: int, shared: Mapping[int, BnStatistics]) -> None:
        admitted = {sender: statistics for sender, statistics in shared.items()
                    if self._admitted(self.hub_gate, sender, frame_id, statistics)}
        for receiver in shared:
            aggregate = mean_of_others(admitted, receiver)
            if aggregate is not None:
                enter_aggregate(self.banks[receiver], frame_id, *aggregate)


# ---------------------------------------------------------------------------------------------
# Fusion


def fuse_frame(
    leader_output: LeaderOutput,
    assignment: Mapping[int, SelectedCell],
    refinements: Mapping[int, tuple[np.ndarray, np.ndarray]],
    fused_boxes: Sequence[Box],
    grid: tuple[int, int],
    method: str = "probability",
) -> FusedMap:
    """Fuse the refinements {follower id: (labels, probabilities)} of the followers' assigned
    cells into the leader's coarse map.

    fused_boxes: every cell's box on the fused grid, row-major. Cells without a refinement keep
    the coarse result.
    """
    pasted = {}
    for follower_id, (labels, probabilities) in refinements.items():
        index = assignment[follower_id].index(grid)
        box = fused_boxes[index]
        pasted[index] = Refinement(box=(box.x0, box.y0, box.x1, box.y1), labels=labels, probabilities=probabilities)
    return fuse_refinements(leader_output.coarse_labels, leader_output.coarse_probabilities, pasted, method)


@dataclass
class TeamFrame:
    """The follower part of one in-process frame: the cell each follower got, their outputs and
    the fused maps by method."""

    assignment: dict[int, SelectedCell]
    followers: dict[int, FollowerOutput]
    fused: dict[str, FusedMap]


def refine_and_fuse(
    frame_id: int,
    leader_output: LeaderOutput,
    team: FollowerTeam,
    capture: Callable[[int], np.ndarray],
    *,
    fused_boxes: Sequence[Box],
    grid: tuple[int, int],
    methods: Sequence[str],
    wire: str = PAPER_WIRE,
) -> TeamFrame:
    """The rest of a frame in one process: assign the selected cells to the team, refine each
    follower's capture (`capture(cell index)` -> image), carry each result through the result
    `wire` (`protocol.received_maps`), fuse by every method in `methods`."""
    assignment = assign_cells(leader_output.cells, list(team.followers))
    outputs = team.refine(frame_id, {fid: capture(cell.index(grid)) for fid, cell in assignment.items()})
    refinements = {fid: received_maps(out.labels, out.probabilities, wire) for fid, out in outputs.items()}
    fused = {method: fuse_frame(leader_output, assignment, refinements, fused_boxes, grid, method)
             for method in methods}
    return TeamFrame(assignment, outputs, fused)
