"""A whole swarm in one process: the reference the distributed runtime and the evaluator must equal.

`InProcessSwarm.run_frame` composes the pipeline's frame step minus the network: the leader
segments its capture and selects cells (`pipeline.leader_step`); each assigned follower captures
the box it was sent (through the GPS round trip, as over the wire) and the team refines and
fuses (`pipeline.refine_and_fuse`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from skyseg_edge.config import MissionConfig
from skyseg_edge.fusion import FusedMap
from skyseg_edge.metrics import confusion_matrix, mean_iou
from skyseg_edge.pipeline import (
    FollowerModel,
    FollowerOutput,
    FollowerTeam,
    LeaderModel,
    LeaderOutput,
    SelectionConfig,
    leader_step,
    refine_and_fuse,
    selection_rng,
)
from skyseg_edge.selection import SelectedCell
from skyseg_edge.world import World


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
                 config: MissionConfig, *, selector: str | None = None):
        self.world = world
        self.leader = leader
        self.team = FollowerTeam(followers, gate=config.bn_gate, topology=config.bn_topology)
        self.config = config
        self.selection = SelectionConfig.of_mission(config)
        if selector is not None:
            self.selection = SelectionConfig(selector, self.selection.stage_weights, self.selection.token_score)

    def run_frame(self, frame_id: int) -> FrameResult:
        index = self.config.first_scene + frame_id
        setup = self.world.setup
        ground_truth = self.world.ground_truth(index)
        leader_output = leader_step(
            self.leader, self.world.leader_image(index), fused_hw=setup.fused_hw, grid=setup.grid,
            k=min(len(self.team.followers), setup.grid[0] * setup.grid[1]), selection=self.selection,
            rng=selection_rng(self.config.seed, frame_id), ground_truth=ground_truth,
        )
        cells = self.world.cells(index)

        def capture(cell_index: int) -> np.ndarray:
            return self.world.follower_image(index, self.world.box_over_the_wire(index, cells[cell_index]))

        frame = refine_and_fuse(frame_id, leader_output, self.team, capture, fused_boxes=self.world.fused_boxes(index),
                                grid=setup.grid, methods=[self.config.fusion], wire=self.config.wire)
        fused = frame.fused[self.config.fusion]
        confusion = confusion_matrix(fused.labels, ground_truth, self.leader.num_classes)
        return FrameResult(frame_id, index, leader_output, frame.assignment, frame.followers, fused, ground_truth,
                           confusion)
