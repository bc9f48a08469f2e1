"""What the Transport puts on a node's own queue.

Subscription callbacks run on Zenoh's threads; they only copy the payload out, stamp the time
and `put_nowait` one of these, so the node decodes in its own thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple


class Received(NamedTuple):
    """One sample on a data key: decode it with `Transport.decode(received, ...)`."""

    key: str
    payload: bytes
    received_wall_ns: int


@dataclass(frozen=True)
class LivelinessEvent:
    """Node `role`/`node_id` joined (its liveliness token appeared) or left (it vanished)."""

    role: str
    node_id: int
    joined: bool
    wall_ns: int
