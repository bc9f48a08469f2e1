"""What the Transport puts on a node's own queue.

Subscription callbacks run on Zenoh's threads; they only copy the payload out, stamp the time
and `put_nowait` one of these, so the node decodes in its own thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from skyseg_edge.protocol import Envelope, Message


class Received(NamedTuple):
    """One sample on a data key: decode it with `Transport.decode(received, ...)`."""

    key: str
    payload: bytes
    received_wall_ns: int


@dataclass(frozen=True)
class Delivery:
    """A checked message in the node's hands: what `Transport.decode` returns.

    received_wall_ns: when the sample reached this process (wall clock); delivery_device_ms: when
    the emulated radio delivers it to this node (device clock; its send stamp without a radio).
    """

    envelope: Envelope
    received_wall_ns: int
    delivery_device_ms: float

    @property
    def message(self) -> Message:
        return self.envelope.message

    @property
    def wall_transit_ms(self) -> float:
        """Sender's stamp to this process, on the wall clock (hosts' clocks agree on one machine)."""
        return max(0.0, (self.received_wall_ns - self.envelope.sent_wall_ns) / 1e6)

    @property
    def device_transit_ms(self) -> float:
        """Sender's radio start to delivery here, on the device clock."""
        return self.delivery_device_ms - self.envelope.sent_device_ms


@dataclass(frozen=True)
class LivelinessEvent:
    """Node `role`/`node_id` joined (its liveliness token appeared) or left (it vanished)."""

    role: str
    node_id: int
    joined: bool
    wall_ns: int
