"""Flying the run matrix over one weather stream, sharing only what is provably identical.

Every run composes the pipeline's frame step (`pipeline`: a leader forward pass, a selection,
the follower team with its statistics sharing, the fusion) for its configuration; a test checks
the runs frame for frame against the in-process reference swarm. What runs share, and why it is
the same:

- Captures and ground truth: `World`'s captures are deterministic functions of (seed, scene,
  camera, box), so one `FrameCaptures` per frame serves every run.
- The leader's forward pass: the leader's computation (capture, LN-adapted SegFormer, coarse map,
  attention maps) does not depend on the followers or on the selector, and its LN statistics
  evolve the same way whoever consumes the result. One `LeaderStream` per (LN form or no
  adaptation, attention maps computed or not) serves every run with that leader; each run then selects its own
  cells from the shared forward pass (`pipeline.select_cells`). Runs whose selector does not read
  attention maps get a forward pass without them, as in `pipeline.leader_step`.
- Fusion: replacement and probability comparison of one run differ only in the fuse step, so a
  run fuses its refinements both ways when its rows need both.

Followers are never shared: a follower's adaptation state depends on every capture it saw and on
its peers, so each run has its own team. Every run starts from fresh models (deep copies of the
loaded checkpoints).
"""

from __future__ import annotations

import copy
from collections import defaultdict
from dataclasses import dataclass, field

import cv2
import numpy as np

from skyseg_edge.config import DEFAULT_LN_FORM
from skyseg_edge.evaluation.byzantine import byzantine_statistics
from skyseg_edge.evaluation.matrix import LEADER_ROLE, LN_OFF, Run, SingleUavRun, SwarmRun
from skyseg_edge.fusion import FusedMap
from skyseg_edge.metrics import confusion_matrix
from skyseg_edge.models import Checkpoint
from skyseg_edge.pipeline import (
    FollowerModel,
    FollowerOutput,
    FollowerTeam,
    LeaderForward,
    LeaderModel,
    LeaderOutput,
    follower_step,
    leader_forward,
    refine_and_fuse,
    select_cells,
    selection_rng,
)
from skyseg_edge.selection import SelectedCell, selector
from skyseg_edge.world import World


class FrameCaptures:
    """What the world shows in one frame, computed once and read by every run.

    Follower captures are taken through the GPS round trip, as in InProcessSwarm, and kept per
    cell index; the single-UAV view is taken on first use.
    """

    def __init__(self, world: World, frame_id: int, scene_index: int):
        self.world = world
        self.frame_id = frame_id
        self.scene_index = scene_index
        self.ground_truth = world.ground_truth(scene_index)
        self.fused_boxes = world.fused_boxes(scene_index)
        self.leader_image = world.leader_image(scene_index)
        self._cells = world.cells(scene_index)
        self._follower_images: dict[int, np.ndarray] = {}
        self._single_uav_image: np.ndarray | None = None

    def follower_image(self, cell_index: int) -> np.ndarray:
        if cell_index not in self._follower_images:
            box = self.world.box_over_the_wire(self.scene_index, self._cells[cell_index])
            self._follower_images[cell_index] = self.world.follower_image(self.scene_index, box)
        return self._follower_images[cell_index]

    @property
    def single_uav_image(self) -> np.ndarray:
        if self._single_uav_image is None:
            self._single_uav_image = self.world.single_uav_image(self.scene_index)
        return self._single_uav_image


class LeaderStream:
    """A leader model flown over the weather stream; one forward pass per frame for all its runs."""

    def __init__(self, checkpoint: Checkpoint, *, ln_form: str, attention: bool):
        """ln_form: one of `config.LN_FORMS`, or `LN_OFF` for a leader that does not adapt."""
        adapt = ln_form != LN_OFF
        self.leader = LeaderModel(copy.deepcopy(checkpoint), adapt=adapt, ln_form=ln_form if adapt else DEFAULT_LN_FORM)
        self.attention = attention

    def forward(self, image: np.ndarray, fused_hw: tuple[int, int]) -> LeaderForward:
        return leader_forward(self.leader, image, fused_hw=fused_hw, attention=self.attention)


def leader_stream_key(run: SwarmRun) -> tuple[str, bool]:
    """(the leader's LN form or `LN_OFF`, attention maps): runs with the same key share a leader stream."""
    return (run.ln_form if run.leader_adapts else LN_OFF), selector(run.selection.selector).uses_attention


def follower_team(checkpoint: Checkpoint, run: SwarmRun) -> FollowerTeam:
    """The run's followers 1..n, each a fresh copy of `checkpoint`, its byzantine one tampering."""
    followers = {i: FollowerModel(copy.deepcopy(checkpoint), adapt=run.adapt, bn_aggregation=run.bn_aggregation)
                 for i in range(1, run.followers + 1)}
    tamper = {run.byzantine_id: byzantine_statistics(run.byzantine)} if run.byzantine else None
    return FollowerTeam(followers, tamper=tamper, gate=run.bn_gate, share=run.share_statistics)


@dataclass
class RunResult:
    """A run's scores over the frames of one weather stream.

    frame_confusions: per fusion method (None for runs without refinements), one confusion
    matrix per frame, in frame order; `confusions` sums them.
    follower_confusions: per follower id, its refinements against the ground truth of their boxes.
    refinements: follower results received; fusion_data_bytes / bnstats_data_bytes: their data
    bytes summed (BN statistics counted once per peer they go to); bn_refused: peers' statistics
    the followers' BN gates refused (`FollowerTeam.refused`).
    """

    num_classes: int
    frame_confusions: dict[str | None, list[np.ndarray]] = field(default_factory=dict)
    follower_confusions: dict[int, np.ndarray] = field(default_factory=dict)
    frames: int = 0
    refinements: int = 0
    fusion_data_bytes: int = 0
    bnstats_data_bytes: int = 0
    bn_refused: int = 0

    @property
    def confusions(self) -> dict[str | None, np.ndarray]:
        """Per fusion method, the confusion matrix summed over all frames."""
        return {fusion: sum(matrices) for fusion, matrices in self.frame_confusions.items()}

    def add(self, fusion: str | None, prediction: np.ndarray, ground_truth: np.ndarray) -> None:
        self.frame_confusions.setdefault(fusion, []).append(
            confusion_matrix(prediction, ground_truth, self.num_classes))

    def add_follower(self, follower_id: int, labels: np.ndarray, ground_truth: np.ndarray) -> None:
        """One refinement, labels (h, w) resized to its box, against the box's ground truth."""
        if labels.shape != ground_truth.shape:
            labels = cv2.resize(labels, ground_truth.shape[::-1], interpolation=cv2.INTER_NEAREST)
        matrix = confusion_matrix(labels, ground_truth, self.num_classes)
        if follower_id in self.follower_confusions:
            self.follower_confusions[follower_id] += matrix
        else:
            self.follower_confusions[follower_id] = matrix

    def add_refinements(self, outputs: dict[int, FollowerOutput], *, shared: bool = True) -> None:
        """One frame's refinements; their BN statistics counted if `shared` with the peers."""
        peers = len(outputs) - 1
        for output in outputs.values():
            self.refinements += 1
            self.fusion_data_bytes += output.labels.nbytes + output.probabilities.nbytes
            if output.statistics is not None and shared:
                self.bnstats_data_bytes += output.statistics.data_bytes * peers

    def bytes_per_follower_per_frame(self) -> tuple[float, float]:
        """(fusion data, BN-stat data) bytes per follower per frame; (0, 0) without followers."""
        if not self.refinements:
            return 0.0, 0.0
        return self.fusion_data_bytes / self.refinements, self.bnstats_data_bytes / self.refinements


@dataclass
class SwarmFrame:
    """One run's frame: the leader's output, the cell each follower got, the followers' outputs
    and the fused maps by method."""

    leader: LeaderOutput
    assignment: dict[int, SelectedCell]
    followers: dict[int, FollowerOutput]
    fused: dict[str, FusedMap]


class SwarmRunner:
    """One swarm run: its selection on a shared leader stream, its own followers, its fusions."""

    def __init__(self, run: SwarmRun, fusions: frozenset[str], team: FollowerTeam | None, *,
                 grid: tuple[int, int], seed: int, num_classes: int):
        self.run = run
        self.fusions = sorted(fusions)
        self.team = team
        self.grid = grid
        self.seed = seed
        self.result = RunResult(num_classes)

    def step(self, captures: FrameCaptures, forward: LeaderForward) -> SwarmFrame:
        frame_id = captures.frame_id
        k = min(self.run.followers, self.grid[0] * self.grid[1])
        leader_output = select_cells(forward, grid=self.grid, k=k, selection=self.run.selection,
                                     rng=selection_rng(self.seed, frame_id), ground_truth=captures.ground_truth)
        self.result.frames += 1
        if self.team is None:
            self.result.add(None, leader_output.coarse_labels, captures.ground_truth)
            return SwarmFrame(leader_output, {}, {}, {})
        frame = refine_and_fuse(frame_id, leader_output, self.team, captures.follower_image,
                                fused_boxes=captures.fused_boxes, grid=self.grid, methods=self.fusions,
                                wire=self.run.wire)
        self.result.add_refinements(frame.followers, shared=self.run.share_statistics)
        self.result.bn_refused = sum(self.team.refused.values())
        for follower_id, output in frame.followers.items():
            box = captures.fused_boxes[frame.assignment[follower_id].index(self.grid)]
            self.result.add_follower(follower_id, output.labels, captures.ground_truth[box.y0:box.y1, box.x0:box.x1])
        for method, fused_map in frame.fused.items():
            self.result.add(method, fused_map.labels, captures.ground_truth)
        return SwarmFrame(leader_output, frame.assignment, frame.followers, frame.fused)


class SingleUavRunner:
    """One high-cost UAV: a follower-view checkpoint on the whole scene at the fused size, with
    the model's own adaptation alone if `adapt` (no peers), else none."""

    def __init__(self, checkpoint: Checkpoint, num_classes: int, *, adapt: bool = False):
        self.model = FollowerModel(copy.deepcopy(checkpoint), adapt=adapt)
        self.result = RunResult(num_classes)

    def step(self, captures: FrameCaptures) -> FollowerOutput:
        output = follower_step(self.model, captures.single_uav_image)
        self.result.frames += 1
        self.result.add(None, output.labels, captures.ground_truth)
        return output


class InferenceLog:
    """Wall time of every forward pass, by (model name, input (height, width))."""

    def __init__(self) -> None:
        self.wall_ms: dict[tuple[str, tuple[int, int]], list[float]] = defaultdict(list)

    def record(self, model_name: str, input_hw: tuple[int, int], wall_ms: float) -> None:
        self.wall_ms[(model_name, tuple(input_hw))].append(wall_ms)

    def mean_ms(self, model_name: str, input_hw: tuple[int, int]) -> float | None:
        times = self.wall_ms.get((model_name, tuple(input_hw)))
        return float(np.mean(times)) if times else None


class WeatherStream:
    """Every run of the matrix over one weather's frames, advancing frame by frame from fresh models.

    Frame f shows scene f of the split (a mission with `first_scene` 0).

    checkpoints: loaded once per role; each run deep-copies what it needs, so the loaded ones stay
    untouched (adaptation swaps norm layers in place).
    """

    def __init__(self, world: World, checkpoints: dict[str, Checkpoint], runs: dict[Run, frozenset[str]], *,
                 seed: int, log: InferenceLog | None = None):
        self.world = world
        self.log = log if log is not None else InferenceLog()
        self.checkpoints = checkpoints
        leader = checkpoints[LEADER_ROLE]
        num_classes = leader.num_classes
        grid = world.setup.grid
        self.streams: dict[tuple[str, bool], LeaderStream] = {}
        self.swarm_runners: dict[SwarmRun, SwarmRunner] = {}
        self.single_runners: dict[SingleUavRun, SingleUavRunner] = {}
        for run, fusions in runs.items():
            if isinstance(run, SingleUavRun):
                self.single_runners[run] = SingleUavRunner(checkpoints[run.role], num_classes, adapt=run.adapt)
                continue
            key = leader_stream_key(run)
            if key not in self.streams:
                self.streams[key] = LeaderStream(leader, ln_form=key[0], attention=key[1])
            team = follower_team(checkpoints[run.follower_role], run) if run.followers else None
            self.swarm_runners[run] = SwarmRunner(run, fusions, team, grid=grid, seed=seed, num_classes=num_classes)

    def step(self, frame_id: int) -> dict[Run, SwarmFrame | FollowerOutput]:
        """Fly frame `frame_id` in every run; returns each run's frame."""
        setup = self.world.setup
        captures = FrameCaptures(self.world, frame_id, frame_id)
        frames: dict[Run, SwarmFrame | FollowerOutput] = {}
        forwards = {key: stream.forward(captures.leader_image, setup.fused_hw) for key, stream in self.streams.items()}
        leader_name = self.checkpoints[LEADER_ROLE].model_name
        for forward in forwards.values():
            self.log.record(leader_name, setup.leader_hw, forward.inference_wall_ms)
        for run, runner in self.swarm_runners.items():
            frames[run] = frame = runner.step(captures, forwards[leader_stream_key(run)])
            follower_name = self.checkpoints[run.follower_role].model_name
            for output in frame.followers.values():
                self.log.record(follower_name, setup.follower_hw, output.timings_ms["follower_inference_ms"])
        for run, runner in self.single_runners.items():
            frames[run] = output = runner.step(captures)
            self.log.record(self.checkpoints[run.role].model_name, setup.fused_hw,
                            output.timings_ms["follower_inference_ms"])
        return frames

    def results(self) -> dict[Run, RunResult]:
        return {**{run: r.result for run, r in self.swarm_runners.items()},
                **{run: r.result for run, r in self.single_runners.items()}}
