"""Byte counters: messages, data bytes and payload bytes, sent and received.

Counted per message type (`patch_request`, `result`, `bnstats`), per link (`sender->receiver`,
node names such as `follower-2->leader`) and per frame id (split by message type, and by link). Data bytes are
the arrays only; payload bytes are the whole Zenoh payload, header included (DESIGN section 3).
Rejected payloads are counted per key kind (`malformed`) and per key kind and reason
(`rejected`: `wire` for a payload that is not a valid message, otherwise what the message got
wrong about the mission, such as `scene_index` or `not_member`); samples dropped because the
node's queue for their kind (and sender) was full are counted per key kind (`dropped`). All
methods are thread-safe; `snapshot()` is JSON-able.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from dataclasses import asdict, dataclass

from skyseg_edge.emulation.link import link_name
from skyseg_edge.transport.zenoh_log import ZenohRefusals

SENT = "sent"
RECEIVED = "received"


@dataclass
class Tally:
    messages: int = 0
    data_bytes: int = 0
    payload_bytes: int = 0

    def add(self, data_bytes: int, payload_bytes: int) -> None:
        self.messages += 1
        self.data_bytes += data_bytes
        self.payload_bytes += payload_bytes


class _Direction:
    """The tallies of one direction (sent or received)."""

    def __init__(self) -> None:
        self.by_type: dict[str, Tally] = defaultdict(Tally)
        self.by_link: dict[str, Tally] = defaultdict(Tally)
        self.by_frame: dict[int, dict[str, Tally]] = defaultdict(lambda: defaultdict(Tally))
        self.by_frame_link: dict[int, dict[str, Tally]] = defaultdict(lambda: defaultdict(Tally))

    def add(self, msg_type: str, link: str, frame_id: int, data_bytes: int, payload_bytes: int) -> None:
        for tally in (self.by_type[msg_type], self.by_link[link], self.by_frame[frame_id][msg_type],
                      self.by_frame_link[frame_id][link]):
            tally.add(data_bytes, payload_bytes)

    def snapshot(self) -> dict:
        return {
            "by_type": {name: asdict(t) for name, t in sorted(self.by_type.items())},
            "by_link": {name: asdict(t) for name, t in sorted(self.by_link.items())},
            "by_frame": {
                str(frame): {name: asdict(t) for name, t in sorted(types.items())}
                for frame, types in sorted(self.by_frame.items())
            },
            "by_frame_link": {
                str(frame): {name: asdict(t) for name, t in sorted(links.items())}
                for frame, links in sorted(self.by_frame_link.items())
            },
        }


class ByteCounters:
    """Thread-safe transmission counters of one node."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._directions = {SENT: _Direction(), RECEIVED: _Direction()}
        self._malformed: dict[str, int] = defaultdict(int)
        self._rejected: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        self._dropped: dict[str, int] = defaultdict(int)
        #: What Zenoh refused before the node saw it (`zenoh_log`), on a secure node.
        self.zenoh_refusals: ZenohRefusals | None = None

    def record(
        self,
        direction: str,
        msg_type: str,
        *,
        sender: str,
        receiver: str,
        frame_id: int,
        data_bytes: int,
        payload_bytes: int,
    ) -> None:
        """Count one message; `direction` is `SENT` or `RECEIVED`."""
        with self._lock:
            self._directions[direction].add(
                msg_type, link_name(sender, receiver), frame_id, data_bytes, payload_bytes
            )

    def record_malformed(self, key_kind: str, reason: str = "wire") -> None:
        """Count one rejected payload by key kind (`patch`, `result`, ...) and reason."""
        with self._lock:
            self._malformed[key_kind] += 1
            self._rejected[key_kind][reason] += 1

    def record_dropped(self, key_kind: str) -> None:
        """Count one sample dropped because the node's queue was full."""
        with self._lock:
            self._dropped[key_kind] += 1

    def snapshot(self) -> dict:
        """{"sent": {...}, "received": {...}, "malformed": {kind: n}, "rejected": {kind: {reason:
        n}}, "dropped": {kind: n}, and on a secure node "zenoh_refused" (`ZenohRefusals.snapshot`)},
        where each direction has `by_type`, `by_link`, `by_frame` (frame -> type) and
        `by_frame_link` (frame -> link) tallies of
        {"messages", "data_bytes", "payload_bytes"}."""
        with self._lock:
            return {
                SENT: self._directions[SENT].snapshot(),
                RECEIVED: self._directions[RECEIVED].snapshot(),
                "malformed": dict(sorted(self._malformed.items())),
                "rejected": {kind: dict(sorted(reasons.items())) for kind, reasons in sorted(self._rejected.items())},
                "dropped": dict(sorted(self._dropped.items())),
                **({"zenoh_refused": self.zenoh_refusals.snapshot()} if self.zenoh_refusals else {}),
            }
