"""What the Transport puts on a node's own queue, and that queue: the `Inbox`.

Subscription callbacks run on Zenoh's threads; they only copy the payload out, stamp the time
and `put_nowait` one of these, so the node decodes in its own thread.

The `Inbox` keeps one bounded lane per message kind and sender (patch requests; each follower's
results; each peer's BN statistics; liveliness events) and hands items out lane by lane in
turn, so a flood on one key fills only its own lane: it never drops or delays another key's
messages, and what a node holds stays bounded whatever arrives.
"""

from __future__ import annotations

import collections
import queue
import threading
import time
from dataclasses import dataclass
from typing import NamedTuple

from skyseg_edge.protocol import Envelope, Message
from skyseg_edge.transport import keys

#: Items one lane holds before it refuses more (`queue.Full`, counted as dropped by the
#: Transport). A node takes its whole inbox between two frames, so a real sender never has more
#: than a frame's messages waiting: one request, one result, one BN payload per peer.
LANE_CAPACITY = {keys.PATCH: 16, keys.RESULT: 8, keys.BNSTATS: 8, keys.BNAGGREGATE: 8, keys.BNCALL: 8,
                 keys.ALIVE: 1024}
#: Lanes an inbox opens at most (one per kind and sender); items for more senders are refused.
MAX_LANES = 64


class Received(NamedTuple):
    """One sample on a data key: decode it with `Transport.decode(received, ...)`."""

    key: str
    payload: bytes
    received_wall_ns: int


@dataclass(frozen=True)
class Delivery:
    """A checked message in the node's hands: what `Transport.decode` returns.

    received_wall_ns: when the message was in this node's hands on the wall clock (when the
    sample reached this process; in real time, when the radio delivers it, see
    `transport/session.py`); delivery_device_ms: when the emulated radio delivers it to this
    node (device clock; its send stamp without a radio).
    """

    envelope: Envelope
    received_wall_ns: int
    delivery_device_ms: float

    @property
    def message(self) -> Message:
        return self.envelope.message

    @property
    def wall_transit_ms(self) -> float:
        """Sender's stamp to this node's hands, on the wall clock (hosts' clocks agree on one machine)."""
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


def _lane_of(item: object) -> tuple[str, int]:
    """(kind, sender id) of an inbox item: the leader (0) sends patch requests, a result's key
    names its follower, a BN-stat key its sender; liveliness events share one lane."""
    if isinstance(item, LivelinessEvent):
        return keys.ALIVE, 0
    parsed = keys.parse_key(item.key)
    return parsed.kind, parsed.sender_id


class Inbox:
    """A node's queue with one bounded lane per (kind, sender); `get` takes the lanes in turn.

    Drop-in for the `queue.Queue` the Transport's subscriptions fill: `put_nowait` raises
    `queue.Full` when the item's lane is full, `get(timeout)` / `get_nowait` raise `queue.Empty`.
    Thread-safe.
    """

    def __init__(self, capacity: dict[str, int] | None = None, max_lanes: int = MAX_LANES) -> None:
        self._capacity = {**LANE_CAPACITY, **(capacity or {})}
        self._max_lanes = max_lanes
        self._lanes: dict[tuple[str, int], collections.deque] = {}
        self._ready: collections.deque[tuple[str, int]] = collections.deque()
        self._changed = threading.Condition()

    def put_nowait(self, item: Received | LivelinessEvent) -> None:
        lane = _lane_of(item)
        with self._changed:
            items = self._lanes.get(lane)
            if items is None:
                if len(self._lanes) >= self._max_lanes:
                    raise queue.Full
                items = self._lanes[lane] = collections.deque()
            if len(items) >= self._capacity[lane[0]]:
                raise queue.Full
            if not items:
                self._ready.append(lane)
            items.append(item)
            self._changed.notify()

    def get(self, timeout: float | None = None) -> Received | LivelinessEvent:
        """The next item, lanes in turn; waits at most `timeout` seconds (None: forever)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._changed:
            while not self._ready:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    raise queue.Empty
                self._changed.wait(remaining)
            lane = self._ready.popleft()
            items = self._lanes[lane]
            item = items.popleft()
            if items:
                self._ready.append(lane)
            else:
                del self._lanes[lane]
            return item

    def get_nowait(self) -> Received | LivelinessEvent:
        return self.get(timeout=0)

    def qsize(self) -> int:
        with self._changed:
            return sum(len(items) for items in self._lanes.values())
