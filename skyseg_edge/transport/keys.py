"""Key expressions of the swarm (DESIGN section 2) and node names.

    <swarm>/patch/<follower>         leader -> follower      PatchRequest
    <swarm>/result/<follower>        follower -> leader      RefinementResult
    <swarm>/bnstats/<to>/<from>      follower -> follower    BnStats (one put per peer; all-to-all)
                                     follower -> leader      BnStats (<to> = 0; the star topology)
    <swarm>/bnaggregate/<follower>   leader -> follower      BnAggregate (the star topology)
    <swarm>/bncall/<follower>        leader -> follower      BnCall (the star topology)
    <swarm>/alive/<role>/<id>        liveliness token of every node
    <swarm>/members                  the leader's queryable: followers whose tokens it holds
    <swarm>/holder/<role>/<id>       every node's queryable: when it announced itself
    <swarm>/report/<follower>        follower's queryable   its report (JSON), asked by the leader
                                                            at the end of the mission

Ids are non-negative decimal integers without leading zeros; the leader's id is 0.
"""

from __future__ import annotations

import re
from typing import NamedTuple

PATCH = "patch"
RESULT = "result"
BNSTATS = "bnstats"
BNAGGREGATE = "bnaggregate"
BNCALL = "bncall"
ALIVE = "alive"
MEMBERS = "members"
HOLDER = "holder"
REPORT = "report"

LEADER = "leader"
FOLLOWER = "follower"
ROLES = (LEADER, FOLLOWER)
LEADER_ID = 0

#: Characters that would change a key expression's meaning (chunk separator, wildcards,
#: verbatim chunks, selector parameters and fragments).
_FORBIDDEN_SWARM_CHARS = frozenset("/*$#?")
_ID = re.compile(r"0|[1-9][0-9]*")
#: Number of id chunks after `<swarm>/<kind>`.
_ID_CHUNKS = {PATCH: 1, RESULT: 1, BNSTATS: 2, BNAGGREGATE: 1, BNCALL: 1, REPORT: 1}
#: Data key kinds the leader puts on (their one id chunk names the follower they go to).
FROM_LEADER = frozenset({PATCH, BNAGGREGATE, BNCALL})


class ParsedKey(NamedTuple):
    """A key split into its parts. `role` is set for liveliness keys only."""

    swarm: str
    kind: str
    ids: tuple[int, ...]
    role: str | None = None

    @property
    def sender_id(self) -> int:
        """The id of the node that puts on this data key: the leader's on a patch, BN-aggregate or
        BN-call key, else the last id (a result's follower, a BN-stat key's sender, a report's follower)."""
        return LEADER_ID if self.kind in FROM_LEADER else self.ids[-1]


def validate_swarm(swarm: str) -> str:
    """`swarm` if it is a usable single key chunk, else ValueError."""
    if not isinstance(swarm, str) or not swarm:
        raise ValueError("swarm name must be a non-empty string")
    bad = sorted(_FORBIDDEN_SWARM_CHARS.intersection(swarm))
    if bad or swarm != swarm.strip():
        raise ValueError(f"swarm name {swarm!r} must not contain {bad or 'surrounding spaces'}")
    return swarm


def _id(node_id: int) -> str:
    if isinstance(node_id, bool) or not isinstance(node_id, int) or node_id < 0:
        raise ValueError(f"node ids are non-negative integers, got {node_id!r}")
    return str(node_id)


def _role(role: str) -> str:
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    return role


def node_name(role: str, node_id: int) -> str:
    """The name a node uses as sender and in link names: `leader`, `follower-<id>`."""
    return LEADER if _role(role) == LEADER else f"{FOLLOWER}-{_id(node_id)}"


def patch_key(swarm: str, follower_id: int) -> str:
    return f"{validate_swarm(swarm)}/{PATCH}/{_id(follower_id)}"


def result_key(swarm: str, follower_id: int) -> str:
    return f"{validate_swarm(swarm)}/{RESULT}/{_id(follower_id)}"


def bnstats_key(swarm: str, to_id: int, from_id: int) -> str:
    return f"{validate_swarm(swarm)}/{BNSTATS}/{_id(to_id)}/{_id(from_id)}"


def bnaggregate_key(swarm: str, follower_id: int) -> str:
    """The key of the leader's BN aggregates for follower `follower_id` (the star topology)."""
    return f"{validate_swarm(swarm)}/{BNAGGREGATE}/{_id(follower_id)}"


def bncall_key(swarm: str, follower_id: int) -> str:
    """The key of the leader's calls for follower `follower_id`'s BN statistics (the star topology)."""
    return f"{validate_swarm(swarm)}/{BNCALL}/{_id(follower_id)}"


def report_key(swarm: str, follower_id: int) -> str:
    """The key of follower `follower_id`'s report queryable."""
    return f"{validate_swarm(swarm)}/{REPORT}/{_id(follower_id)}"


def alive_key(swarm: str, role: str, node_id: int) -> str:
    return f"{validate_swarm(swarm)}/{ALIVE}/{_role(role)}/{_id(node_id)}"


def members_key(swarm: str) -> str:
    """The leader's members queryable (`transport.membership`)."""
    return f"{validate_swarm(swarm)}/{MEMBERS}"


def holder_key(swarm: str, role: str, node_id: int) -> str:
    """A node's holder queryable (`transport.membership`)."""
    return f"{validate_swarm(swarm)}/{HOLDER}/{_role(role)}/{_id(node_id)}"


def all_patch_requests(swarm: str) -> str:
    """Subscription expression: patch requests to every follower."""
    return f"{validate_swarm(swarm)}/{PATCH}/*"


def all_results(swarm: str) -> str:
    """Subscription expression: results of every follower."""
    return f"{validate_swarm(swarm)}/{RESULT}/*"


def bnstats_to(swarm: str, to_id: int) -> str:
    """Subscription expression: BN stats from every peer addressed to `to_id`."""
    return f"{validate_swarm(swarm)}/{BNSTATS}/{_id(to_id)}/*"


def all_alive(swarm: str) -> str:
    """Liveliness subscription expression: every node of the swarm."""
    return f"{validate_swarm(swarm)}/{ALIVE}/*/*"


def _parse_id(chunk: str, key: str) -> int:
    if not _ID.fullmatch(chunk):
        raise ValueError(f"key {key!r}: {chunk!r} is not a node id")
    return int(chunk)


def parse_key(key: str) -> ParsedKey:
    """Split a concrete key of the swarm into (swarm, kind, ids[, role]); ValueError if it is
    not one of the keys above."""
    chunks = str(key).split("/")
    if len(chunks) < 3:
        raise ValueError(f"key {key!r} has too few chunks")
    swarm, kind, rest = chunks[0], chunks[1], chunks[2:]
    validate_swarm(swarm)
    if kind == ALIVE:
        if len(rest) != 2 or rest[0] not in ROLES:
            raise ValueError(f"key {key!r}: expected {swarm}/{ALIVE}/<role>/<id>")
        return ParsedKey(swarm, kind, (_parse_id(rest[1], key),), rest[0])
    if kind not in _ID_CHUNKS:
        raise ValueError(f"key {key!r}: unknown kind {kind!r}")
    if len(rest) != _ID_CHUNKS[kind]:
        raise ValueError(f"key {key!r}: {kind} keys have {_ID_CHUNKS[kind]} id chunk(s)")
    return ParsedKey(swarm, kind, tuple(_parse_id(chunk, key) for chunk in rest))
