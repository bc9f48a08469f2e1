"""The sender's tally of messages the emulated link dropped whole (`--link ...,drop=P`).

A dropped message took its airtime on the sender's radio but was never put on Zenoh, so it is
not in the `sent` tallies (which are what went on the network); it is counted here instead, by
message type and by link, in the node's counter snapshot as `lost_on_link`:

    {"lost_on_link": {"by_type": {"result": {"messages", "data_bytes", "payload_bytes"}, ...},
                      "by_link": {"follower-1->leader": {...}, ...}}}

`sent` + `lost_on_link` is what the sender's radio carried.
"""

from __future__ import annotations

from dataclasses import asdict

from skyseg_edge.transport.counters import ByteCounters, Tally, link_name

LOST_ON_LINK = "lost_on_link"


class CountersWithLinkLoss(ByteCounters):
    """`ByteCounters` that also count the messages the link dropped (`record_lost`)."""

    def __init__(self) -> None:
        super().__init__()
        self._lost_by_type: dict[str, Tally] = {}
        self._lost_by_link: dict[str, Tally] = {}

    def record_lost(self, msg_type: str, *, sender: str, receiver: str, data_bytes: int, payload_bytes: int) -> None:
        """Count one message the link dropped whole."""
        with self._lock:
            for tallies, name in ((self._lost_by_type, msg_type), (self._lost_by_link, link_name(sender, receiver))):
                tallies.setdefault(name, Tally()).add(data_bytes, payload_bytes)

    def snapshot(self) -> dict:
        snapshot = super().snapshot()
        with self._lock:
            snapshot[LOST_ON_LINK] = {
                "by_type": {name: asdict(t) for name, t in sorted(self._lost_by_type.items())},
                "by_link": {name: asdict(t) for name, t in sorted(self._lost_by_link.items())},
            }
        return snapshot
