"""The wire format's bounds, field by field: every PatchRequest, RefinementResult and BnStats
field at its limit (accepted) and one past it (refused), on construction and through `decode`,
and the header size of the result the followers really send."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from skyseg_edge import protocol
from skyseg_edge.nodes import stages
from skyseg_edge.protocol import BnAggregate, BnCall, BnStats, DecodeError, PatchRequest, RefinementResult, decode, encode

MAX_INT = 2**63 - 1
GPS = ((45.1, 7.60), (45.1, 7.61), (45.09, 7.61), (45.09, 7.60))


def request(**changes) -> PatchRequest:
    fields = dict(frame_id=7, follower_id=2, scene_index=41, patch=(1, 0), grid=(2, 2), box=(0, 400, 600, 800),
                  box_gps=GPS, capture_hw=(400, 600), deadline_device_ms=1250.5, participants=(1, 2, 3))
    return PatchRequest(**{**fields, **changes})


def result(hw=(4, 6), **changes) -> RefinementResult:
    fields = dict(frame_id=7, follower_id=2, patch=(1, 0), labels=np.zeros(hw, np.int16),
                  probabilities=np.full(hw, 0.5, np.float32), timings_ms={"inference_wall_ms": 4.0})
    return RefinementResult(**{**fields, **changes})


def bnstats(channels=8, **changes) -> BnStats:
    fields = dict(frame_id=7, sender_id=2, layout_fingerprint="fp", means=np.zeros(channels, np.float16),
                  variances=np.ones(channels, np.float16))
    return BnStats(**{**fields, **changes})


def round_trip(message, **checks):
    return decode(encode(message, swarm="skyseg", sender="follower-2"), **checks).message


def body_changed(message, **fields) -> bytes:
    """The payload of `message` with body fields replaced on the wire (bypassing the constructor)."""
    payload = encode(message, swarm="skyseg", sender="follower-2")
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(payload[:4096])
    header = unpacker.unpack()
    end = unpacker.tell()
    data = payload[end + (-end % 8):]
    header["body"].update(fields)
    packed = msgpack.packb(header)
    return packed + bytes(-len(packed) % 8) + data


def refused(make, **changes):
    with pytest.raises((TypeError, ValueError)) as error:
        make(**changes)
    return str(error.value)


# -- integers: [0, 2**63 - 1], no bools, no floats -----------------------------------------

@pytest.mark.parametrize("name", ["frame_id", "follower_id", "scene_index"])
def test_request_integers_span_zero_to_int64_max(name):
    for value in (0, MAX_INT, np.int64(5), np.uint8(3)):
        accepted = request(**{name: value}, participants=())
        assert getattr(accepted, name) == int(value) and type(getattr(accepted, name)) is int
    assert getattr(round_trip(request(**{name: MAX_INT}, participants=())), name) == MAX_INT
    for value, complaint in ((-1, name), (MAX_INT + 1, "9223372036854775807"), (True, "bool"),
                             (np.bool_(True), "bool"), (1.0, "float"), ("1", "str")):
        assert complaint in refused(request, **{name: value}, participants=())


@pytest.mark.parametrize(("make", "name"), [(result, "frame_id"), (result, "follower_id"),
                                            (bnstats, "frame_id"), (bnstats, "sender_id")])
def test_result_and_bnstats_integers(make, name):
    assert getattr(make(**{name: MAX_INT}), name) == MAX_INT
    assert getattr(make(**{name: 0}), name) == 0
    for value in (-1, MAX_INT + 1, False, 2.0):
        refused(make, **{name: value})


def test_frame_id_past_int64_is_refused_on_the_wire():
    payload = encode(result(), swarm="skyseg", sender="follower-2")
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(payload[:4096])
    header = unpacker.unpack()
    end = unpacker.tell()
    header["frame_id"] = 2**64 - 1
    packed = msgpack.packb(header)
    with pytest.raises(DecodeError, match="frame_id"):
        decode(packed + bytes(-len(packed) % 8) + payload[end + (-end % 8):])


# -- patch and grid ----------------------------------------------------------------------------

def test_patch_row_and_column_must_lie_on_the_grid():
    assert request(patch=(1, 2), grid=(2, 3)).patch == (1, 2)
    assert request(patch=(0, 0), grid=(1, 1)).grid == (1, 1)
    assert "outside the 2x3 grid" in refused(request, patch=(2, 0), grid=(2, 3))
    assert "outside the 2x3 grid" in refused(request, patch=(0, 3), grid=(2, 3))
    assert "outside" in refused(request, patch=(1, 2), grid=(2, 2))
    assert "patch[1]" in refused(request, patch=(0, -1))
    assert "grid[0]" in refused(request, patch=(0, 0), grid=(0, 2))
    assert "grid[1]" in refused(request, patch=(0, 0), grid=(2, 0))
    assert "patch must have 2 items" in refused(request, patch=(0, 0, 0))
    with pytest.raises(DecodeError, match="outside the 2x2 grid"):
        decode(body_changed(request(), patch=[0, 2]))


def test_result_patch_is_two_non_negative_integers():
    assert result(patch=(0, 0)).patch == (0, 0)
    assert "patch[0]" in refused(result, patch=(-1, 0))
    assert "patch[1]" in refused(result, patch=(0, -1))
    refused(result, patch=(0,))


# -- box -----------------------------------------------------------------------------------------

def test_box_needs_x0_below_x1_and_y0_below_y1():
    assert request(box=(0, 0, 1, 1)).box == (0, 0, 1, 1)
    assert "x0 < x1 and y0 < y1" in refused(request, box=(5, 0, 5, 10))
    assert "x0 < x1 and y0 < y1" in refused(request, box=(6, 0, 5, 10))
    assert "x0 < x1 and y0 < y1" in refused(request, box=(0, 10, 5, 10))
    assert "x0 < x1 and y0 < y1" in refused(request, box=(0, 11, 5, 10))
    assert "box[1]" in refused(request, box=(0, -1, 5, 10))
    assert "box must have 4 items" in refused(request, box=(0, 0, 5))
    with pytest.raises(DecodeError, match="y0 < y1"):
        decode(body_changed(request(), box=[0, 800, 600, 400]))


# -- GPS corners ---------------------------------------------------------------------------------

@pytest.mark.parametrize(("lat", "lon"), [(90.0, 180.0), (-90.0, -180.0), (0, 0), (np.float32(45.5), 7)])
def test_gps_corners_at_the_limits_are_accepted(lat, lon):
    corners = request(box_gps=((lat, lon),) * 4).box_gps
    assert corners == ((float(lat), float(lon)),) * 4 and all(type(v) is float for c in corners for v in c)


@pytest.mark.parametrize(("corner", "complaint"), [
    ((90.001, 0.0), "box_gps[0].lat"), ((-90.001, 0.0), "box_gps[0].lat"),
    ((0.0, 180.001), "box_gps[0].lon"), ((0.0, -180.001), "box_gps[0].lon"),
    ((math.nan, 0.0), "finite"), ((0.0, math.inf), "finite"), ((0.0, True), "bool"), (("0", 0.0), "str"),
])
def test_gps_corners_past_the_limits_are_refused(corner, complaint):
    assert complaint in refused(request, box_gps=(corner,) + GPS[1:])


def test_gps_needs_four_corners_of_two_values():
    assert "box_gps must have 4 items" in refused(request, box_gps=GPS[:3])
    assert "box_gps[3] must have 2 items" in refused(request, box_gps=GPS[:3] + ((1.0, 2.0, 3.0),))
    with pytest.raises(DecodeError, match="lon"):
        decode(body_changed(request(), box_gps=[[45.0, 181.0]] * 4))


# -- capture size, deadline, participants --------------------------------------------------------

def test_capture_size_is_at_least_one_pixel_and_at_most_max_hw_on_decode():
    assert request(capture_hw=(1, 1)).capture_hw == (1, 1)
    assert "capture_hw[0]" in refused(request, capture_hw=(0, 600))
    assert "capture_hw[1]" in refused(request, capture_hw=(400, 0))
    assert round_trip(request(capture_hw=(4096, 4096))).capture_hw == (4096, 4096)
    for hw in ((4097, 4096), (4096, 4097)):
        with pytest.raises(DecodeError, match="exceeds the limit 4096x4096"):
            round_trip(request(capture_hw=hw))
    assert round_trip(request(capture_hw=(300, 500)), max_hw=(300, 500)).capture_hw == (300, 500)
    with pytest.raises(DecodeError, match="capture_hw 301x500"):
        round_trip(request(capture_hw=(301, 500)), max_hw=(300, 500))
    assert protocol.DEFAULT_MAX_HW == (4096, 4096)


def test_deadline_is_a_finite_non_negative_number():
    assert request(deadline_device_ms=0).deadline_device_ms == 0.0
    assert type(request(deadline_device_ms=3).deadline_device_ms) is float
    assert round_trip(request(deadline_device_ms=1e15)).deadline_device_ms == 1e15
    for value, complaint in ((-0.001, "deadline_device_ms must be in"), (math.inf, "finite"),
                             (math.nan, "finite"), (True, "bool"), ("1", "str")):
        assert complaint in refused(request, deadline_device_ms=value)


def test_participants_bound_unique_and_including_the_addressee():
    assert request(participants=()).participants == ()
    assert request(participants=np.array([2, 5])).participants == (2, 5)
    many = tuple(range(256))
    assert request(participants=many).participants == many
    assert "names 257 followers, at most 256" in refused(request, participants=tuple(range(257)))
    assert protocol.messages.MAX_PARTICIPANTS == 256
    assert "repeats" in refused(request, participants=(2, 3, 3))
    assert "addressee" in refused(request, participants=(1, 3))
    assert "participants[1]" in refused(request, participants=(2, -1))
    assert "sequence of follower ids" in refused(request, participants=2)
    assert "sequence of follower ids" in refused(request, participants={2})
    with pytest.raises(DecodeError, match="at most 256"):
        decode(body_changed(request(), participants=list(range(257))))


# -- results ---------------------------------------------------------------------------------------

def test_result_arrays_are_exact_dtypes_of_one_shape():
    assert result(hw=(1, 1)).hw == (1, 1) and result(hw=(3, 5)).data_bytes == 3 * 5 * 6
    assert "<i2" in refused(result, labels=np.zeros((4, 6), np.int32))
    assert "<f4" in refused(result, probabilities=np.zeros((4, 6), np.float64))
    assert "<i2" in refused(result, labels=np.zeros((4, 6), ">i2"))
    assert "differ in shape" in refused(result, labels=np.zeros((4, 5), np.int16))
    assert "non-empty 2-D" in refused(result, labels=np.zeros((0, 6), np.int16),
                                      probabilities=np.zeros((0, 6), np.float32))
    assert "non-empty 2-D" in refused(result, labels=np.zeros(6, np.int16), probabilities=np.zeros(6, np.float32))
    assert "numpy array" in refused(result, labels=[[0]])


def test_result_labels_and_probabilities_ranges_on_decode():
    labels = np.full((2, 3), 22, np.int16)
    assert round_trip(result(labels=labels, probabilities=np.ones((2, 3), np.float32)), num_classes=23).hw == (2, 3)
    assert round_trip(result(labels=labels * 0, probabilities=np.zeros((2, 3), np.float32))).hw == (2, 3)
    with pytest.raises(DecodeError, match=r"outside \[0, 22\)"):
        round_trip(result(labels=labels, probabilities=np.ones((2, 3), np.float32)), num_classes=22)
    assert round_trip(result(labels=np.full((2, 3), 30000, np.int16), probabilities=np.ones((2, 3), np.float32)))
    with pytest.raises(DecodeError, match="below 0"):
        round_trip(result(labels=np.full((2, 3), -1, np.int16), probabilities=np.ones((2, 3), np.float32)))
    for bad in (np.float32(1.0001), np.float32(-1e-7)):
        probabilities = np.full((2, 3), 0.5, np.float32)
        probabilities[1, 2] = bad
        with pytest.raises(DecodeError, match=r"outside \[0, 1\]"):
            round_trip(result(hw=(2, 3), probabilities=probabilities))
    probabilities = np.full((2, 3), 0.5, np.float32)
    probabilities[0, 0] = np.nan
    with pytest.raises(DecodeError, match="NaN"):
        round_trip(result(hw=(2, 3), probabilities=probabilities))


def test_result_size_limit_on_decode():
    assert round_trip(result(hw=(3, 5)), max_hw=(3, 5)).hw == (3, 5)
    for max_hw in ((2, 5), (3, 4)):
        with pytest.raises(DecodeError, match="result 3x5"):
            round_trip(result(hw=(3, 5)), max_hw=max_hw)


def test_timings_bounds():
    timings = {f"stage_{i}_wall_ms": float(i) for i in range(32)}
    assert result(timings_ms=timings).timings_ms == timings
    assert "33 entries, at most 32" in refused(result, timings_ms={**timings, "one_more": 1.0})
    assert result(timings_ms={"x" * 64: 0.0}).timings_ms == {"x" * 64: 0.0}
    assert "1 to 64 characters" in refused(result, timings_ms={"x" * 65: 0.0})
    assert "1 to 64 characters" in refused(result, timings_ms={"": 0.0})
    assert "must be in" in refused(result, timings_ms={"a": -0.5})
    assert "finite" in refused(result, timings_ms={"a": math.inf})
    assert "must be a dict" in refused(result, timings_ms=[("a", 1.0)])
    assert "string" in refused(result, timings_ms={1: 1.0})


def test_the_result_header_the_followers_send_is_576_bytes():
    timings = {f"{stage}_{clock}_ms": 123.456 for stage in stages.FOLLOWER_STAGES for clock in ("wall", "device")}
    for hw in ((400, 600), (300, 400)):
        message = result(hw=hw, frame_id=12, timings_ms=timings)
        size = protocol.encoded_size(message, swarm="skyseg", sender="follower-2")
        assert size - message.data_bytes == 576 and message.data_bytes == hw[0] * hw[1] * 6


# -- BN statistics --------------------------------------------------------------------------------

def test_bnstats_fingerprint_and_arrays():
    assert bnstats(layout_fingerprint="f" * 128).layout_fingerprint == "f" * 128
    assert "1 to 128 characters" in refused(bnstats, layout_fingerprint="f" * 129)
    assert "1 to 128 characters" in refused(bnstats, layout_fingerprint="")
    assert "string" in refused(bnstats, layout_fingerprint=5)
    assert "<f2" in refused(bnstats, means=np.zeros(8, np.float32))
    assert "<f2" in refused(bnstats, variances=np.zeros(8, ">f2"))
    assert "differ in length" in refused(bnstats, variances=np.ones(7, np.float16))
    assert "non-empty 1-D" in refused(bnstats, means=np.zeros((2, 4), np.float16))
    assert "non-empty 1-D" in refused(bnstats, means=np.zeros(0, np.float16), variances=np.zeros(0, np.float16))
    assert bnstats(channels=1).channels == 1 and bnstats(channels=5).data_bytes == 20


def test_bnstats_checks_on_decode():
    assert round_trip(bnstats(), bn_fingerprint="fp", bn_channels=8).channels == 8
    with pytest.raises(DecodeError, match="does not match"):
        round_trip(bnstats(), bn_fingerprint="other")
    with pytest.raises(DecodeError, match="8 BN channels, the local model has 9"):
        round_trip(bnstats(), bn_channels=9)
    variances = np.ones(8, np.float16)
    variances[3] = 0.0
    assert round_trip(bnstats(variances=variances)).channels == 8
    variances[3] = -0.0009765625
    with pytest.raises(DecodeError, match="negative"):
        round_trip(bnstats(variances=variances))
    for name in ("means", "variances"):
        for bad in (np.inf, -np.inf, np.nan):
            values = np.ones(8, np.float16)
            values[7] = bad
            with pytest.raises(DecodeError, match=f"{name} contain NaN or infinity"):
                round_trip(bnstats(**{name: values}))


def test_bnstats_channel_limit(monkeypatch):
    assert protocol.MAX_BN_CHANNELS == 2**20
    monkeypatch.setattr(protocol.contents, "MAX_BN_CHANNELS", 8)
    assert round_trip(bnstats(channels=8)).channels == 8
    with pytest.raises(DecodeError, match="9 BN channels exceed the limit 8"):
        round_trip(bnstats(channels=9))


# -- header names and stamps ----------------------------------------------------------------------

def test_swarm_and_sender_names_and_the_device_stamp():
    message = result()
    envelope = decode(encode(message, swarm="s" * 128, sender="n" * 128, sent_device_ms=0.0))
    assert (envelope.swarm, envelope.sender, envelope.sent_device_ms) == ("s" * 128, "n" * 128, 0.0)
    for fields in (dict(swarm="s" * 129, sender="n"), dict(swarm="s", sender="n" * 129),
                   dict(swarm="", sender="n"), dict(swarm="s", sender="n", sent_device_ms=-1.0)):
        with pytest.raises(ValueError):
            encode(message, **fields)
    stamped = decode(encode(message, swarm="s", sender="n", sent_device_ms=12.25))
    assert stamped.sent_device_ms == 12.25 and stamped.payload_bytes == len(encode(message, swarm="s", sender="n"))
    assert stamped.data_bytes == message.data_bytes


def test_a_header_over_the_limit_is_refused_when_encoding(monkeypatch):
    big = {f"{i:064d}": 1.0 for i in range(32)}
    assert protocol.encoded_size(result(timings_ms=big), swarm="s" * 128, sender="n" * 128) < 4096
    size = len(encode(result(), swarm="s", sender="n")) - result().data_bytes
    monkeypatch.setattr(protocol.codec, "MAX_HEADER_BYTES", size - 8)
    with pytest.raises(ValueError, match=f"at most {size - 8} allowed"):
        encode(result(), swarm="s", sender="n")


def test_the_wire_constants():
    assert protocol.SCHEMA_VERSION == 1
    assert protocol.codec.DATA_ALIGN_BYTES == 8 and protocol.codec.MAX_HEADER_BYTES == 4096
    assert protocol.codec.MAX_NAME_CHARS == 128
    assert (protocol.RESULT_BYTES_PER_PIXEL, protocol.BN_BYTES_PER_CHANNEL, protocol.PAPER_BN_CHANNELS) == (6, 4, 17_872)
    assert protocol.messages.MAX_TIMINGS == 32 and protocol.messages.MAX_TIMING_NAME_CHARS == 64
    assert protocol.messages.MAX_FINGERPRINT_CHARS == 128
    assert (protocol.messages.MAX_LATITUDE_DEG, protocol.messages.MAX_LONGITUDE_DEG) == (90.0, 180.0)
    assert protocol.codec.HEADER_FIELDS == {"schema_version", "msg_type", "swarm", "sender", "frame_id",
                                            "sent_wall_ns", "sent_device_ms", "body", "arrays"}
    assert protocol.codec.ARRAY_FIELDS == {"dtype", "shape", "offset", "nbytes"}
    assert protocol.MESSAGE_TYPES == {"patch_request": PatchRequest, "result": RefinementResult, "bnstats": BnStats,
                                      "bnaggregate": BnAggregate, "bncall": BnCall}
    payload = encode(request(), swarm="skyseg", sender="leader")
    assert payload[:17] == b"\x89\xaeschema_version\x01"
    assert payload[17:40] == b"\xa8msg_type\xadpatch_request"
