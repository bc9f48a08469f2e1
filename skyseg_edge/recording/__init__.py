"""Recordings of a mission: MCAP files with every wire message and viewer channels
(`recorder`), what their channels declare (`schemas`), and reading them back (`reader`).
docs/recording.md describes the whole.

Needs the optional `mcap` package (`pip install 'skyseg-edge[record]'`); it is imported only
when a recording is written or read.
"""

from __future__ import annotations

from pathlib import Path

from skyseg_edge.transport.keys import FOLLOWER, node_name


def follower_recording_path(path: str | Path, follower_id: int) -> Path:
    """Where follower `follower_id` of a swarm recorded to `path` writes its side:
    `runs/demo.mcap` -> `runs/demo-follower-2.mcap`."""
    path = Path(path)
    return path.with_name(f"{path.stem}-{node_name(FOLLOWER, follower_id)}{path.suffix}")
