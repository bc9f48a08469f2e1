"""Property tests: `decode` raises DecodeError and nothing else, whatever it is fed, and every
valid message survives a round trip."""

from __future__ import annotations

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from skyseg_edge.protocol import BnStats, DecodeError, PatchRequest, RefinementResult, decode, encode

NUM_CLASSES = 23
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def decode_or_decode_error(payload: bytes, **checks) -> None:
    """Passes if `decode` returns or raises DecodeError; any other exception fails the test."""
    try:
        decode(payload, **checks)
    except DecodeError:
        pass


def small_valid_payloads() -> list[bytes]:
    rng = np.random.default_rng(1)
    messages = [
        PatchRequest(
            frame_id=3,
            follower_id=1,
            scene_index=9,
            patch=(0, 1),
            grid=(2, 2),
            box=(600, 0, 1200, 400),
            box_gps=((45.0, 7.0), (45.0, 7.1), (44.9, 7.1), (44.9, 7.0)),
            capture_hw=(400, 600),
            deadline_device_ms=900.0,
        ),
        RefinementResult(
            frame_id=3,
            follower_id=1,
            patch=(0, 1),
            labels=rng.integers(0, NUM_CLASSES, (3, 5)).astype(np.int16),
            probabilities=rng.random((3, 5), dtype=np.float32),
            timings_ms={"inference_wall_ms": 40.0},
        ),
        BnStats(
            frame_id=3,
            sender_id=1,
            layout_fingerprint="fp",
            means=rng.normal(size=7).astype(np.float16),
            variances=rng.random(7).astype(np.float16),
        ),
    ]
    return [encode(m, swarm="skyseg", sender="follower-1") for m in messages]


VALID = small_valid_payloads()
valid_payloads = st.sampled_from(VALID)

msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=8,
)


@FUZZ
@given(st.binary(max_size=512))
def test_random_bytes_raise_only_decode_error(payload):
    decode_or_decode_error(payload)


@FUZZ
@given(msgpack_values, st.binary(max_size=64))
def test_random_msgpack_headers_raise_only_decode_error(header, data):
    decode_or_decode_error(msgpack.packb(header) + data)


@FUZZ
@given(valid_payloads, st.lists(st.integers(min_value=0), min_size=1, max_size=8))
def test_bit_flips_raise_only_decode_error(payload, positions):
    flipped = bytearray(payload)
    for position in positions:
        bit = position % (len(flipped) * 8)
        flipped[bit // 8] ^= 1 << (bit % 8)
    decode_or_decode_error(bytes(flipped), num_classes=NUM_CLASSES, bn_fingerprint="fp", bn_channels=7)


@FUZZ
@given(valid_payloads, st.data())
def test_truncations_and_extensions_raise_decode_error(payload, data):
    cut = data.draw(st.integers(min_value=0, max_value=len(payload) - 1))
    tail = data.draw(st.binary(min_size=1, max_size=16))
    for mutated in (payload[:cut], payload + tail):
        try:
            decode(mutated)
        except DecodeError:
            continue
        raise AssertionError(f"accepted a payload of {len(mutated)} bytes (valid: {len(payload)})")


def _paths(node, prefix=()):
    """Every path into the nested maps and lists of a header."""
    yield prefix
    if isinstance(node, dict):
        for key, child in node.items():
            yield from _paths(child, (*prefix, key))
    elif isinstance(node, list):
        for index, child in enumerate(node):
            yield from _paths(child, (*prefix, index))


@FUZZ
@given(valid_payloads, st.data(), msgpack_values)
def test_header_field_changes_raise_only_decode_error(payload, data, value):
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(payload)
    header = unpacker.unpack()
    end = unpacker.tell()
    path = data.draw(st.sampled_from([p for p in _paths(header) if p]))
    node = header
    for step in path[:-1]:
        node = node[step]
    node[path[-1]] = value
    packed = msgpack.packb(header)
    mutated = packed + bytes(-len(packed) % 8) + payload[end + (-end % 8) :]
    decode_or_decode_error(mutated, num_classes=NUM_CLASSES)


@settings(max_examples=100, deadline=None)
@given(
    hnp.arrays(
        np.int16,
        hnp.array_shapes(min_dims=2, max_dims=2, max_side=9),
        elements=st.integers(0, NUM_CLASSES - 1),
    ),
    st.integers(min_value=0, max_value=2**40),
    st.floats(min_value=0.0, max_value=1e9),
)
def test_any_valid_result_round_trips(labels, frame_id, sent_device_ms):
    probabilities = np.linspace(0.0, 1.0, labels.size, dtype=np.float32).reshape(labels.shape)
    result = RefinementResult(
        frame_id=frame_id, follower_id=4, patch=(0, 0), labels=labels, probabilities=probabilities
    )
    envelope = decode(
        encode(result, swarm="skyseg", sender="follower-4", sent_device_ms=sent_device_ms),
        num_classes=NUM_CLASSES,
    )
    np.testing.assert_array_equal(envelope.message.labels, labels)
    np.testing.assert_array_equal(envelope.message.probabilities, probabilities)
    assert (envelope.message.frame_id, envelope.sent_device_ms) == (frame_id, sent_device_ms)
    assert envelope.data_bytes == labels.size * 6
