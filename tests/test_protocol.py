"""Wire format: round trips, zero-copy decoding, the paper's byte counts, and each rejection."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from skyseg_edge.protocol import (
    PAPER_BN_CHANNELS,
    PAPER_BNSTATS_BYTES,
    PAPER_RESULT_BYTES,
    SCHEMA_VERSION,
    BnAggregate,
    BnCall,
    BnStats,
    DecodeError,
    PatchRequest,
    RefinementResult,
    decode,
    encode,
    encoded_size,
)

NUM_CLASSES = 23
FINGERPRINT = "deeplabv3plus-mobilenetv2/60/17872/5b1c0e9a"


def make_request(**changes) -> PatchRequest:
    fields = dict(
        frame_id=7,
        follower_id=2,
        scene_index=41,
        patch=(1, 0),
        grid=(2, 2),
        box=(0, 400, 600, 800),
        box_gps=((45.1, 7.60), (45.1, 7.61), (45.09, 7.61), (45.09, 7.60)),
        capture_hw=(400, 600),
        deadline_device_ms=1250.5,
        participants=(1, 2, 3),
    )
    return PatchRequest(**{**fields, **changes})


def make_result(hw=(400, 600), seed=0, **changes) -> RefinementResult:
    rng = np.random.default_rng(seed)
    fields = dict(
        frame_id=7,
        follower_id=2,
        patch=(1, 0),
        labels=rng.integers(0, NUM_CLASSES, hw).astype(np.int16),
        probabilities=rng.random(hw, dtype=np.float32),
        timings_ms={"capture_wall_ms": 3.5, "inference_wall_ms": 41.0, "inference_device_ms": 172.6},
    )
    return RefinementResult(**{**fields, **changes})


def make_bnstats(channels=PAPER_BN_CHANNELS, seed=0, **changes) -> BnStats:
    rng = np.random.default_rng(seed)
    fields = dict(
        frame_id=7,
        sender_id=2,
        layout_fingerprint=FINGERPRINT,
        means=rng.normal(size=channels).astype(np.float16),
        variances=rng.random(channels).astype(np.float16),
    )
    return BnStats(**{**fields, **changes})


def split(payload: bytes) -> tuple[dict, bytes]:
    """(header, data section) of a payload."""
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(payload[:4096])
    header = unpacker.unpack()
    end = unpacker.tell()
    return header, payload[end + (-end % 8) :]


def join(header: dict, data: bytes) -> bytes:
    packed = msgpack.packb(header)
    return packed + bytes(-len(packed) % 8) + data


def with_header(payload: bytes, change) -> bytes:
    header, data = split(payload)
    change(header)
    return join(header, data)


def rejected(payload: bytes, **checks) -> str:
    with pytest.raises(DecodeError) as error:
        decode(payload, **checks)
    return str(error.value)


# -- round trips ----------------------------------------------------------------------------


def test_patch_request_round_trips_with_its_envelope():
    request = make_request()
    envelope = decode(encode(request, swarm="skyseg", sender="leader", sent_device_ms=812.25))
    assert envelope.message == request
    assert (envelope.swarm, envelope.sender, envelope.sent_device_ms) == ("skyseg", "leader", 812.25)
    assert envelope.sent_wall_ns > 0
    assert envelope.data_bytes == 0


def test_result_round_trips_arrays_and_timings():
    result = make_result()
    payload = encode(result, swarm="skyseg", sender="follower-2")
    decoded = decode(payload, expected_type=RefinementResult, num_classes=NUM_CLASSES).message
    np.testing.assert_array_equal(decoded.labels, result.labels)
    np.testing.assert_array_equal(decoded.probabilities, result.probabilities)
    assert (decoded.frame_id, decoded.follower_id, decoded.patch) == (7, 2, (1, 0))
    assert decoded.timings_ms == result.timings_ms


def test_bnstats_round_trip_with_matching_local_layout():
    stats = make_bnstats()
    envelope = decode(
        encode(stats, swarm="skyseg", sender="follower-2"),
        bn_fingerprint=FINGERPRINT,
        bn_channels=PAPER_BN_CHANNELS,
    )
    np.testing.assert_array_equal(envelope.message.means, stats.means)
    np.testing.assert_array_equal(envelope.message.variances, stats.variances)
    assert envelope.message.layout_fingerprint == FINGERPRINT


def test_non_contiguous_arrays_are_sent_in_c_order():
    labels = np.arange(24, dtype=np.int16).reshape(4, 6) % NUM_CLASSES
    result = make_result(labels=labels.T, probabilities=np.zeros((6, 4), np.float32))
    decoded = decode(encode(result, swarm="s", sender="follower-2")).message
    np.testing.assert_array_equal(decoded.labels, labels.T)


def test_constructor_canonicalises_numpy_scalars_and_lists():
    request = make_request(frame_id=np.int64(7), box=[np.int32(0), 400, 600, 800], patch=np.array([1, 0]))
    assert request.frame_id == 7 and type(request.frame_id) is int
    assert request.box == (0, 400, 600, 800) and request.patch == (1, 0)


@pytest.mark.parametrize(
    "changes, complaint",
    [
        (dict(patch=(2, 0)), "outside the 2x2 grid"),
        (dict(box=(600, 400, 0, 800)), "x0 < x1"),
        (dict(frame_id=-1), "frame_id"),
        (dict(frame_id=True), "bool"),
        (dict(deadline_device_ms=math.nan), "finite"),
        (dict(box_gps=((91.0, 7.6),) * 4), "lat"),
        (dict(participants=(1, 3)), "addressee"),
        (dict(participants=(2, 2)), "repeats"),
    ],
)
def test_constructor_rejects_invalid_requests(changes, complaint):
    with pytest.raises((TypeError, ValueError), match=complaint):
        make_request(**changes)


def test_constructor_rejects_wrong_dtypes_and_mismatched_shapes():
    with pytest.raises(TypeError, match="<i2"):
        make_result(labels=np.zeros((4, 6), np.int64), probabilities=np.zeros((4, 6), np.float32))
    with pytest.raises(ValueError, match="differ in shape"):
        make_result(labels=np.zeros((4, 6), np.int16), probabilities=np.zeros((6, 4), np.float32))
    with pytest.raises(ValueError, match="differ in length"):
        make_bnstats(variances=np.zeros(3, np.float16))


# -- zero copy and byte counts ---------------------------------------------------------------


def test_decoded_arrays_are_aligned_read_only_views_on_the_payload():
    for message in (make_result(), make_bnstats()):
        payload = encode(message, swarm="skyseg", sender="follower-2")
        decoded = decode(payload).message
        whole = np.frombuffer(payload, np.uint8)
        for name in message.ARRAYS:
            array = getattr(decoded, name)
            assert np.shares_memory(array, whole), name
            assert array.base is not None and array.base.base is payload, name
            assert array.flags.aligned and not array.flags.writeable, name


@pytest.mark.parametrize(
    "capture_wh, data_bytes",
    [((600, 400), 1_440_000), ((400, 300), 720_000)],  # the paper's SDD and FloodNet settings
)
def test_result_data_bytes_match_the_paper(capture_wh, data_bytes):
    width, height = capture_wh
    result = make_result(hw=(height, width))
    payload = encode(result, swarm="skyseg", sender="follower-2")
    envelope = decode(payload)
    assert result.data_bytes == envelope.data_bytes == data_bytes
    assert envelope.payload_bytes == len(payload)
    overhead = (len(payload) - data_bytes) / data_bytes
    print(f"result {width}x{height}: header {len(payload) - data_bytes} B = {overhead:.4%} of data")
    assert overhead < 0.001


def test_the_papers_byte_figures_are_the_messages_data_bytes():
    """The named figures the bench and the emulation use are what a real message carries."""
    assert PAPER_RESULT_BYTES == make_result(hw=(400, 600)).data_bytes == 1_440_000
    assert PAPER_BNSTATS_BYTES == make_bnstats().data_bytes == 71_488


def test_bnstats_data_bytes_match_the_paper():
    stats = make_bnstats()
    payload = encode(stats, swarm="skyseg", sender="follower-2")
    assert stats.data_bytes == decode(payload).data_bytes == 71_488
    overhead = (len(payload) - 71_488) / 71_488
    print(f"bnstats C={PAPER_BN_CHANNELS}: header {len(payload) - 71_488} B = {overhead:.3%} of data")
    assert overhead < 0.01


def test_data_section_starts_at_a_multiple_of_8_after_zero_padding():
    for message in (make_request(), make_result(hw=(3, 5)), make_bnstats(channels=3)):
        payload = encode(message, swarm="skyseg", sender="x")
        unpacker = msgpack.Unpacker()
        unpacker.feed(payload)
        unpacker.unpack()
        end = unpacker.tell()
        start = len(payload) - message.data_bytes
        assert start % 8 == 0 and start - end < 8
        assert payload[end:start] == bytes(start - end)


# -- rejections ------------------------------------------------------------------------------


def _set(path: str, value):
    """A header change: set the value at a dotted path."""

    def change(header: dict) -> None:
        *parents, last = path.split(".")
        node = header
        for name in parents:
            node = node[name]
        node[last] = value

    return change


def _drop(path: str):
    def change(header: dict) -> None:
        *parents, last = path.split(".")
        node = header
        for name in parents:
            node = node[name]
        del node[last]

    return change


@pytest.mark.parametrize(
    "change, complaint",
    [
        (_set("schema_version", SCHEMA_VERSION + 1), "unknown schema version"),
        (_set("schema_version", True), "unknown schema version"),
        (_set("msg_type", "telemetry"), "unknown message type"),
        (_drop("sender"), "missing fields ['sender']"),
        (_set("extra", 1), "unknown fields ['extra']"),
        (_set("frame_id", "7"), "frame_id must be an integer"),
        (_set("sent_device_ms", float("nan")), "sent_device_ms must be finite"),
        (_set("swarm", ""), "swarm must have 1 to"),
        (_drop("body.timings_ms"), "missing fields ['timings_ms']"),
        (_set("body.patch", [1]), "patch must have 2 items"),
        (_set("body.timings_ms", {"inference_wall_ms": -1.0}), "timings_ms"),
        (_set("arrays.labels.dtype", "<i4"), "dtype '<i4', expected '<i2'"),
        (_set("arrays.labels.shape", [600, 400, 1]), "shape must have 2 items"),
        (_set("arrays.labels.shape", [600, 400]), "differ in shape"),
        (_set("arrays.labels.shape", [400, 601]), "is not 480000 bytes"),
        (_set("arrays.probabilities.offset", 2), "not aligned to 4 bytes"),
        (_set("arrays.labels.offset", 0), "gap or overlap"),
        (_set("arrays", {}), "missing fields"),
    ],
)
def test_decode_rejects_bad_headers(change, complaint):
    payload = with_header(encode(make_result(), swarm="skyseg", sender="follower-2"), change)
    assert complaint in rejected(payload)


def test_decode_rejects_payloads_that_are_not_headers():
    assert "not msgpack" in rejected(b"\xc1" + bytes(20))  # 0xc1 is never used by msgpack
    assert "not a map" in rejected(msgpack.packb([1, 2, 3]))
    assert "truncated" in rejected(msgpack.packb({"a": 1})[:-1])
    assert "truncated" in rejected(b"")
    assert "payload must be bytes" in rejected("text")


def test_decode_rejects_truncated_and_padded_data():
    payload = encode(make_result(hw=(4, 6)), swarm="skyseg", sender="follower-2")
    assert "data section is truncated" in rejected(payload[:-1])
    assert "trailing bytes" in rejected(payload + b"\0")


def test_decode_rejects_non_zero_header_padding():
    header, data = split(encode(make_result(hw=(4, 6)), swarm="skyseg", sender="follower-2"))
    while len(msgpack.packb(header)) % 8 == 0:  # make room for at least one padding byte
        header["sender"] += "x"
    packed = msgpack.packb(header)
    padding = b"\1" + bytes(-len(packed) % 8 - 1)
    assert "padding is not zero" in rejected(packed + padding + data)


def test_decode_rejects_the_wrong_message_type():
    payload = encode(make_request(), swarm="skyseg", sender="leader")
    assert "expected a result message, got patch_request" in rejected(payload, expected_type=RefinementResult)


def test_decode_rejects_out_of_range_contents():
    labels = np.zeros((4, 6), np.int16)
    labels[1, 2] = NUM_CLASSES
    probabilities = np.full((4, 6), 0.5, np.float32)
    cases = [
        (make_result(labels=labels, probabilities=probabilities), dict(num_classes=23), "outside [0, 23)"),
        (make_result(labels=-labels, probabilities=probabilities), {}, "below 0"),
        (make_result(labels=labels * 0, probabilities=probabilities * np.nan), {}, "NaN"),
        (make_result(labels=labels * 0, probabilities=probabilities + 0.6), {}, "outside [0, 1]"),
        (make_result(labels=labels * 0, probabilities=-probabilities), {}, "outside [0, 1]"),
        (make_result(hw=(400, 600)), dict(max_hw=(300, 600)), "exceeds the limit"),
        (make_request(capture_hw=(5000, 600)), {}, "exceeds the limit"),
        (make_bnstats(variances=-make_bnstats().variances), {}, "negative"),
        (make_bnstats(variances=np.full(PAPER_BN_CHANNELS, np.inf, np.float16)), {}, "variances contain NaN or inf"),
        (make_bnstats(means=np.full(PAPER_BN_CHANNELS, np.nan, np.float16)), {}, "means contain NaN"),
        (make_bnstats(), dict(bn_fingerprint="segformer-b1/0/0/0"), "does not match the local model"),
        (make_bnstats(), dict(bn_channels=17_000), "the local model has 17000"),
    ]
    for message, checks, complaint in cases:
        payload = encode(message, swarm="skyseg", sender="follower-2")
        assert complaint in rejected(payload, **checks), complaint


def test_decode_error_is_a_value_error():
    assert issubclass(DecodeError, ValueError)


def test_encoded_size_is_the_payload_size_whatever_the_timestamps():
    for message in (make_request(), make_result(), make_bnstats()):
        size = encoded_size(message, swarm="skyseg", sender="follower-2")
        for device_ms in (0.0, 1.5, 123456789.25):
            assert len(encode(message, swarm="skyseg", sender="follower-2", sent_device_ms=device_ms)) == size


def make_bnaggregate(**changes) -> BnAggregate:
    stats = make_bnstats()
    fields = dict(frame_id=7, follower_id=1, contributors=(2, 3), layout_fingerprint=FINGERPRINT,
                  means=stats.means, variances=stats.variances)
    return BnAggregate(**{**fields, **changes})


def test_bnaggregate_round_trips_with_its_contributors_and_the_papers_bytes():
    aggregate = make_bnaggregate()
    envelope = decode(encode(aggregate, swarm="skyseg", sender="leader"), expected_type=BnAggregate,
                      bn_fingerprint=FINGERPRINT, bn_channels=PAPER_BN_CHANNELS)
    assert envelope.message.contributors == (2, 3) and envelope.message.follower_id == 1
    np.testing.assert_array_equal(envelope.message.means, aggregate.means)
    assert envelope.data_bytes == PAPER_BNSTATS_BYTES


@pytest.mark.parametrize("contributors, complaint", [
    ((), "1 to 256"), ((3, 2), "ascending"), ((2, 2), "ascending"), ((1, 2), "addressee"), ((0, 2), "must be in"),
])
def test_bnaggregate_refuses_contributors_that_cannot_be(contributors, complaint):
    with pytest.raises(ValueError, match=complaint):
        make_bnaggregate(contributors=contributors)
    payload = with_header(encode(make_bnaggregate(), swarm="skyseg", sender="leader"),
                          _set("body.contributors", list(contributors)))
    assert complaint in rejected(payload)


def test_bnaggregate_of_another_layout_is_refused():
    with pytest.raises(DecodeError, match="fingerprint"):
        decode(encode(make_bnaggregate(), swarm="skyseg", sender="leader"), bn_fingerprint="other-layout")


def test_bncall_round_trips_with_no_data_and_refuses_the_leader_as_addressee():
    payload = encode(BnCall(frame_id=12, follower_id=2), swarm="skyseg", sender="leader", sent_device_ms=4231.7)
    envelope = decode(payload, expected_type=BnCall)
    assert envelope.message == BnCall(frame_id=12, follower_id=2) and envelope.sent_device_ms == 4231.7
    assert envelope.data_bytes == 0 and len(payload) == 144  # docs/wire-format.md
    with pytest.raises(ValueError, match="must be in"):
        BnCall(frame_id=12, follower_id=0)
    assert "must be in" in rejected(with_header(payload, _set("body.follower_id", 0)))
    assert "unknown fields ['extra']" in rejected(with_header(payload, _set("body.extra", 1)))
    with pytest.raises(DecodeError, match="expected a bncall"):
        decode(encode(make_request(), swarm="skyseg", sender="leader"), expected_type=BnCall)
