"""Command-line options of the node processes' frame loop: how long the leader and the followers wait."""

from __future__ import annotations

import argparse

DEFAULT_DEADLINE_MS = 20_000.0
DEFAULT_PEER_WAIT_MS = 5_000.0


def add_timing_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("timing")
    group.add_argument("--deadline-ms", type=float, default=DEFAULT_DEADLINE_MS,
                       help="wall ms the leader waits for a frame's results before fusing what arrived "
                            "(default: %(default)s)")
    group.add_argument("--peer-wait-ms", type=float, default=DEFAULT_PEER_WAIT_MS,
                       help="wall ms a follower waits for its peers' BN statistics of its previous frame "
                            "before it starts the next (default: %(default)s)")
