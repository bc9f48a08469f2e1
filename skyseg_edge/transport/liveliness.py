"""Which nodes of the swarm are alive, from their liveliness tokens.

Every node declares the token `<swarm>/alive/<role>/<id>`; Zenoh drops it when the node's
session closes or its connection is lost (a killed process). `AliveNodes` follows the tokens of
the other nodes and tells the registered queues about every change. With the swarm's member
ids known, a follower token of another id is counted as rejected (`alive`, `not_member`) and
never reported: no one can join a swarm by announcing itself.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

from skyseg_edge.transport import keys
from skyseg_edge.transport.counters import ByteCounters
from skyseg_edge.transport.inbox import LivelinessEvent

log = logging.getLogger(__name__)


class AliveNodes:
    """The set of (role, id) holding a token, this node excluded. Thread-safe."""

    def __init__(self, own: tuple[str, int], counters: ByteCounters, members: frozenset[int] | None = None) -> None:
        self._own = own
        self._counters = counters
        self._members = members
        self._lock = threading.Lock()
        self._alive: set[tuple[str, int]] = set()
        self._inboxes: list[queue.Queue] = []

    def update(self, key: str, present: bool) -> None:
        """A token on `key` appeared (`present`) or vanished; called on a Zenoh thread."""
        try:
            parsed = keys.parse_key(key)
        except ValueError as error:
            log.warning("ignored liveliness token: %s", error)
            return
        node = (parsed.role, parsed.ids[0])
        if node == self._own:
            return
        if node[0] == keys.FOLLOWER and self._members is not None and node[1] not in self._members:
            if present:
                self._counters.record_malformed(keys.ALIVE, "not_member")
                log.warning("ignored the liveliness token of %s: not a member of the swarm", keys.node_name(*node))
            return
        with self._lock:
            if (node in self._alive) == present:
                return
            if present:
                self._alive.add(node)
            else:
                self._alive.discard(node)
            event = LivelinessEvent(node[0], node[1], present, time.time_ns())
            for inbox in self._inboxes:
                self._offer(inbox, event)
        log.info("%s %s", keys.node_name(*node), "joined" if present else "left")

    def add_inbox(self, inbox: queue.Queue) -> None:
        """Send every later change to `inbox`, after a `joined` event for each node alive now."""
        with self._lock:
            self._inboxes.append(inbox)
            now_ns = time.time_ns()
            for role, node_id in sorted(self._alive):
                self._offer(inbox, LivelinessEvent(role, node_id, True, now_ns))

    def followers(self) -> set[int]:
        with self._lock:
            return {node_id for role, node_id in self._alive if role == keys.FOLLOWER}

    def _offer(self, inbox: queue.Queue, event: LivelinessEvent) -> None:
        try:
            inbox.put_nowait(event)
        except queue.Full:
            self._counters.record_dropped(keys.ALIVE)
