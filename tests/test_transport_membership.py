"""The answers on `<swarm>/members` and `<swarm>/holder/<role>/<id>` (transport.membership)."""

from __future__ import annotations

import msgpack
import pytest

from skyseg_edge.transport.membership import (
    MAX_MEMBERS_BYTES,
    NONCE_BYTES,
    decode_holder,
    decode_members,
    encode_holder,
    encode_members,
)


def test_members_round_trip_ascending():
    payload = encode_members({3, 1, 2})
    assert msgpack.unpackb(payload) == [1, 2, 3]
    assert decode_members(payload) == {1, 2, 3}
    assert decode_members(encode_members(set())) == frozenset()


@pytest.mark.parametrize("value", [{"1": 1}, [0], [-1], [True], [1.0], ["1"], 7, None])
def test_members_answers_that_are_not_arrays_of_follower_ids_are_refused(value):
    with pytest.raises(ValueError):
        decode_members(msgpack.packb(value))


def test_members_answers_too_large_or_not_msgpack_are_refused():
    with pytest.raises(ValueError):
        decode_members(msgpack.packb(list(range(1, MAX_MEMBERS_BYTES))))
    with pytest.raises(ValueError):
        decode_members(b"\xc1")  # a byte msgpack never uses


def test_holder_round_trip():
    nonce = bytes(range(NONCE_BYTES))
    assert decode_holder(encode_holder(nonce, 1_766_000_000_000_000_000)) == (nonce, 1_766_000_000_000_000_000)


@pytest.mark.parametrize("value", [
    [b"x" * (NONCE_BYTES - 1), 1], [b"x" * (NONCE_BYTES + 1), 1], ["x" * NONCE_BYTES, 1],
    [b"x" * NONCE_BYTES, -1], [b"x" * NONCE_BYTES, 1.5], [b"x" * NONCE_BYTES, True], [b"x" * NONCE_BYTES],
    [b"x" * NONCE_BYTES, 1, 2], {"nonce": b"x" * NONCE_BYTES}, None,
])
def test_holder_answers_of_another_shape_are_refused(value):
    with pytest.raises(ValueError):
        decode_holder(msgpack.packb(value))
