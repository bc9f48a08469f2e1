"""Who holds a node id: the leader's view of the members, and each holder's own answer.

The leader answers queries on `<swarm>/members` with the ids of the followers whose liveliness
tokens it holds: a msgpack array of follower ids, ascending. A follower that starts asks it in
`Transport.claim`: in the peer topology a newcomer sees another holder of its id only by
connecting to it, so a holder whose host vanished (stopped, powered off, out of radio range) is
invisible to it while the leader still holds that holder's token until its Zenoh lease ends.

Every node also answers on `<swarm>/holder/<role>/<id>` with a msgpack array [nonce (16 random
bytes, this process's own), announced (wall-clock ns when it declared its token)]. A vanished
host that comes back after a newcomer took its id over sees a holder that announced later than
itself there, and stops (`Transport.displaced_by`): the later claimant is the one that checked.
"""

from __future__ import annotations

import msgpack

#: Largest members answer a follower reads (an id is at most 9 bytes of msgpack).
MAX_MEMBERS_BYTES = 4096
#: Bytes of a holder's nonce.
NONCE_BYTES = 16


def encode_members(follower_ids: set[int]) -> bytes:
    """The leader's answer: `follower_ids` as an ascending msgpack array."""
    return msgpack.packb(sorted(follower_ids))


def decode_members(payload: bytes) -> frozenset[int]:
    """The follower ids of a members answer; ValueError if it is not an array of positive ids."""
    if len(payload) > MAX_MEMBERS_BYTES:
        raise ValueError(f"a members answer of {len(payload)} bytes (at most {MAX_MEMBERS_BYTES})")
    try:
        ids = msgpack.unpackb(payload)
    except (ValueError, msgpack.UnpackException) as error:
        raise ValueError(f"a members answer that is not msgpack: {error}") from None
    if not isinstance(ids, list) or not all(type(i) is int and i > 0 for i in ids):
        raise ValueError("a members answer that is not an array of follower ids")
    return frozenset(ids)


def encode_holder(nonce: bytes, announced_wall_ns: int) -> bytes:
    """A holder's answer: its process's nonce and when it announced itself (wall-clock ns)."""
    return msgpack.packb([nonce, announced_wall_ns])


def decode_holder(payload: bytes) -> tuple[bytes, int]:
    """(nonce, announced_wall_ns) of a holder's answer; ValueError if it is not one."""
    try:
        answer = msgpack.unpackb(payload) if len(payload) <= 64 else None
    except (ValueError, msgpack.UnpackException):
        answer = None
    if not (isinstance(answer, list) and len(answer) == 2 and isinstance(answer[0], bytes)
            and len(answer[0]) == NONCE_BYTES and type(answer[1]) is int and answer[1] >= 0):
        raise ValueError("a holder answer that is not [16-byte nonce, announced ns]")
    return answer[0], answer[1]
