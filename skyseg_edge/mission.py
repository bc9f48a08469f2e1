"""A whole swarm in one process: the reference the distributed runtime must equal.

`InProcessSwarm.run_frame` does what the leader and follower processes do for one frame, in the
same order and with the same pipeline step, minus the network: the leader segments its capture
and selects cells; each assigned follower captures the box it was sent (through the GPS round
trip, as over the wire), segments it with the peers' statistics of earlier frames, and shares
its own; the leader fuses. The evaluator runs missions with it; a test checks the swarm's fused
maps against it.

Peer-statistics timing (the rule the follower processes follow too): a follower computes frame t
with, from each peer, that peer's newest statistics of a frame before t, and no older than
`max_age_frames`; the statistics of frame t are shared after frame t's result.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from skyseg_edge.adapt import PeerStatsBank
from skyseg_edge.config import MissionConfig
from skyseg_edge.data import Box
from skyseg_edge.fusion import FusedMap
from skyseg_edge.metrics import confusion_matrix, mean_iou
from skyseg_edge.pipeline import (
    FollowerModel,
    FollowerOutput,
    LeaderModel,
    LeaderOutput,
    SelectionConfig,
    assign_cells,
    follower_step,
    fuse,
    leader_step,
)
from skyseg_edge.selection import SelectedCell
from skyseg_edge.world import World


def selection_rng(seed: int, frame_id: int) -> np.random.Generator:
    """The random selector's generator for one frame (the leader process uses the same)."""
    return np.random.default_rng([seed, frame_id, 0x5E1EC7])


def box_over_the_wire(box: Box, world: World, scene_index: int) -> Box:
    """The box a follower flies to: sent as GPS corners and turned back into scene pixels."""
    geo = world.scene(scene_index).geo
    return Box.from_gps(box.to_gps(geo), geo)


def selection_config(config: MissionConfig) -> SelectionConfig:
    return SelectionConfig(config.selector, tuple(config.stage_weights), config.token_score)


@dataclass
class FrameResult:
    frame_id: int
    scene_index: int
    leader: LeaderOutput
    assignment: dict[int, SelectedCell]
    followers: dict[int, FollowerOutput]
    fused: FusedMap
    ground_truth: np.ndarray
    confusion: np.ndarray = field(repr=False)

    @property
    def miou(self) -> float:
        return mean_iou(self.confusion)


class InProcessSwarm:
    """A leader and followers {id: model} flying one mission over `world`."""

    def __init__(self, world: World, leader: LeaderModel, followers: dict[int, FollowerModel],
                 config: MissionConfig, *, max_age_frames: int = 1, selector: str | None = None):
        self.world = world
        self.leader = leader
        self.followers = dict(sorted(followers.items()))
        self.config = config
        self.selection = selection_config(config)
        if selector is not None:
            self.selection = SelectionConfig(selector, self.selection.stage_weights, self.selection.token_score)
        self.banks = {follower_id: PeerStatsBank(max_age_frames) for follower_id in self.followers}

    def run_frame(self, frame_id: int) -> FrameResult:
        index = self.config.first_scene + frame_id
        setup = self.world.setup
        ground_truth = self.world.ground_truth(index)
        leader_output = leader_step(
            self.leader, self.world.leader_image(index), fused_hw=setup.fused_hw, grid=setup.grid,
            k=min(len(self.followers), setup.grid[0] * setup.grid[1]), selection=self.selection,
            rng=selection_rng(self.config.seed, frame_id), ground_truth=ground_truth,
        )
        assignment = assign_cells(leader_output.cells, list(self.followers))
        cells = self.world.cells(index)
        outputs: dict[int, FollowerOutput] = {}
        for follower_id, cell in assignment.items():
            box = box_over_the_wire(cells[cell.index(setup.grid)], self.world, index)
            peers = [stats for _, stats in self.banks[follower_id].for_frame(frame_id)]
            outputs[follower_id] = follower_step(self.followers[follower_id], self.world.follower_image(index, box),
                                                 peers=peers)
        self._share_statistics(frame_id, outputs)
        refinements = {assignment[i].index(setup.grid): (out.labels, out.probabilities) for i, out in outputs.items()}
        fused = fuse(leader_output, refinements, self.world.fused_boxes(index), self.config.fusion)
        confusion = confusion_matrix(fused.labels, ground_truth, self.leader.num_classes)
        return FrameResult(frame_id, index, leader_output, assignment, outputs, fused, ground_truth, confusion)

    def _share_statistics(self, frame_id: int, outputs: dict[int, FollowerOutput]) -> None:
        """Every participant's statistics of this frame to every other participant's bank."""
        for sender, output in outputs.items():
            if output.statistics is None:
                continue
            for receiver in outputs:
                if receiver != sender:
                    self.banks[receiver].put(sender, frame_id, output.statistics)
