"""Command-line options of the node processes: the groups every node takes, and the frame
loop's timing (how long the leader and the followers wait)."""

from __future__ import annotations

import argparse

from skyseg_edge.arguments import positive_float
from skyseg_edge.config import add_mission_arguments
from skyseg_edge.emulation import add_emulation_arguments
from skyseg_edge.transport.options import add_zenoh_arguments

DEFAULT_DEADLINE_MS = 20_000.0
DEFAULT_PEER_WAIT_MS = 5_000.0


def add_timing_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("timing")
    group.add_argument("--deadline-ms", type=positive_float, default=DEFAULT_DEADLINE_MS,
                       help="wall ms the leader waits for a frame's results before fusing what arrived "
                            "(default: %(default)s)")
    group.add_argument("--peer-wait-ms", type=positive_float, default=DEFAULT_PEER_WAIT_MS,
                       help="wall ms a follower waits for its peers' BN statistics of its previous frame "
                            "before it starts the next (default: %(default)s)")


def add_node_arguments(parser: argparse.ArgumentParser, *, zenoh: bool = True) -> None:
    """The option groups of a node process: mission, emulation, Zenoh and timing. The swarm
    launcher takes them all but Zenoh (it chooses its children's endpoints) and passes them on."""
    add_mission_arguments(parser)
    add_emulation_arguments(parser)
    if zenoh:
        add_zenoh_arguments(parser)
    add_timing_arguments(parser)
