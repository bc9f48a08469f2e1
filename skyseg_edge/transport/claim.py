"""A node's claim on its role and id, and how it learns it was displaced: the parts of
`Transport` (`transport/session.py`) that ask the swarm who else holds this node's id.

- `claim` (at start-up): is another live process holding this node's liveliness token? In the
  peer topology a newcomer sees another holder only by connecting to it, so a follower also asks
  the leader which followers it sees (`<swarm>/members`, `transport/membership.py`).
- `displaced_by` (an idle follower, every few seconds): did another process announce itself
  with this node's role and id later than this one (`<swarm>/holder/<role>/<id>`)?
- The answers this node gives on its own holder key, and the leader's on `<swarm>/members`.
"""

from __future__ import annotations

import logging
import time

import zenoh

from skyseg_edge.transport import keys
from skyseg_edge.transport.membership import (
    decode_holder,
    decode_members,
    encode_holder,
    encode_members,
)

log = logging.getLogger(__name__)

#: How long `claim` asks between two looks for another holder of this node's id.
_CLAIM_POLL_S = 0.25
#: How much longer than its Zenoh lease `claim` waits for the leader to drop a holder this
#: node cannot reach: the leader notices a silent link within a keep-alive period of the
#: lease's end (a quarter of the lease by default).
LEASE_MARGIN = 0.5


class NodeIdTaken(RuntimeError):
    """Another live process of the swarm already holds this node's role and id."""


class IdClaim:
    """The claim and displacement queries of a `Transport` (which this class is mixed into: it
    uses the Transport's session, names, lease, nonce, announce time, counters and liveliness)."""

    def claim(self, wait_s: float) -> None:
        """Look for `wait_s` seconds whether another live process holds this node's liveliness
        token (same swarm, role and id); raise `NodeIdTaken` if one does.

        A killed process's token is gone within milliseconds (its connection closes). A holder
        whose host vanished (stopped, powered off, out of range) keeps its token until its Zenoh
        lease ends, and in the peer topology only the nodes it was connected to see it: a
        follower therefore also asks the leader which followers it sees (`<swarm>/members`).
        A holder the leader sees and this node cannot reach is waited out, with a warning,
        until the leader drops it; one the leader still sees `LEASE_MARGIN` leases later is
        refused like a live holder.
        """
        started = time.monotonic()
        unreachable_since: float | None = None
        while True:
            if self._live_holders():
                raise NodeIdTaken(f"{self.node_name} of swarm {self.swarm!r} is already flying: another process "
                                  f"holds its liveliness token {self._alive_key}; stop it or choose another id")
            now = time.monotonic()
            if self.role == keys.FOLLOWER and self.node_id in self._followers_the_leader_sees():
                if unreachable_since is None:
                    unreachable_since = now
                    log.warning("%s of swarm %r: the leader still sees another holder of this id, which this node "
                                "cannot reach (a host that vanished?); waiting up to %.0f s for its Zenoh lease to "
                                "end", self.node_name, self.swarm, self._lease_s * (1 + LEASE_MARGIN))
                elif now - unreachable_since > self._lease_s * (1 + LEASE_MARGIN):
                    raise NodeIdTaken(f"{self.node_name} of swarm {self.swarm!r} is held by a process the leader "
                                      f"still sees {now - unreachable_since:.0f} s later, past its Zenoh lease "
                                      f"({self._lease_s:.0f} s); stop it or choose another id")
            elif unreachable_since is not None:
                log.warning("%s of swarm %r: the leader dropped the unreachable holder after %.1f s; flying",
                            self.node_name, self.swarm, now - unreachable_since)
                return
            elif now - started >= wait_s:
                return
            time.sleep(_CLAIM_POLL_S)

    def _live_holders(self) -> list[zenoh.Reply]:
        """Replies to a liveliness query on this node's own token: the holders this node reaches."""
        return [reply for reply in self._session.liveliness().get(self._alive_key, timeout=_CLAIM_POLL_S)
                if reply.ok is not None]

    def _followers_the_leader_sees(self) -> frozenset[int]:
        """The follower ids the leader answers on `<swarm>/members` (none without a leader); an
        answer that is not a members array is counted as rejected (`members`, `wire`)."""
        seen: set[int] = set()
        for reply in self._session.get(keys.members_key(self.swarm), timeout=_CLAIM_POLL_S):
            if reply.ok is None:
                continue
            try:
                seen |= decode_members(reply.ok.payload.to_bytes())
            except ValueError as error:
                self.counters.record_malformed(keys.MEMBERS, "wire")
                log.warning("ignored an answer on %s: %s", keys.members_key(self.swarm), error)
        return frozenset(seen)

    def displaced_by(self) -> str | None:
        """Why this node must stop if another process announced itself with this node's role
        and id later than this one did (it took the id over while this one was unreachable: a
        vanished host come back), else None. Asks every holder it reaches
        (`<swarm>/holder/<role>/<id>`); an answer that is not a holder's is counted as rejected
        (`holder`, `wire`)."""
        if self._announced_wall_ns is None:
            return None
        later: list[int] = []
        for reply in self._session.get(keys.holder_key(self.swarm, self.role, self.node_id), timeout=_CLAIM_POLL_S):
            if reply.ok is None:
                continue
            try:
                nonce, announced_wall_ns = decode_holder(reply.ok.payload.to_bytes())
            except ValueError as error:
                self.counters.record_malformed(keys.HOLDER, "wire")
                log.warning("ignored an answer on %s: %s", reply.ok.key_expr, error)
                continue
            if nonce != self._nonce and announced_wall_ns > self._announced_wall_ns:
                later.append(announced_wall_ns)
        if not later:
            return None
        taken = time.strftime("%H:%M:%S", time.gmtime(min(later) / 1e9))
        return (f"another process took {self.node_name} of swarm {self.swarm!r} over at {taken} UTC, "
                f"while this one was unreachable; stopping")

    def _on_holder_query(self, query: zenoh.Query) -> None:
        """This node's answer on its holder key, on a Zenoh thread."""
        query.reply(keys.holder_key(self.swarm, self.role, self.node_id),
                    encode_holder(self._nonce, self._announced_wall_ns))

    def _on_members_query(self, query: zenoh.Query) -> None:
        """The leader's answer on `<swarm>/members`, on a Zenoh thread."""
        query.reply(keys.members_key(self.swarm), encode_members(self._alive.followers()))
