"""Every rejection of the wire format says exactly what was wrong: each error message of the
protocol package, pinned word for word (a changed or swapped message fails here)."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from skyseg_edge.protocol import BnAggregate, BnCall, BnStats, DecodeError, PatchRequest, RefinementResult, decode, encode, fields

GPS = ((45.1, 7.60), (45.1, 7.61), (45.09, 7.61), (45.09, 7.60))


def request(**changes):
    values = dict(frame_id=7, follower_id=2, scene_index=41, patch=(1, 0), grid=(2, 2), box=(0, 400, 600, 800),
                  box_gps=GPS, capture_hw=(400, 600), deadline_device_ms=1250.5, participants=(1, 2, 3))
    return PatchRequest(**{**values, **changes})


def result(hw=(4, 6), **changes):
    values = dict(frame_id=7, follower_id=2, patch=(1, 0), labels=np.zeros(hw, np.int16),
                  probabilities=np.full(hw, 0.5, np.float32), timings_ms={"inference_wall_ms": 4.0})
    return RefinementResult(**{**values, **changes})


def bnstats(channels=8, **changes):
    values = dict(frame_id=7, sender_id=2, layout_fingerprint="fp", means=np.zeros(channels, np.float16),
                  variances=np.ones(channels, np.float16))
    return BnStats(**{**values, **changes})


def round_trip(message, **checks):
    return decode(encode(message, swarm="skyseg", sender="follower-2"), **checks)


def split(payload: bytes):
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(payload[:4096])
    header = unpacker.unpack()
    end = unpacker.tell()
    return header, payload[end + (-end % 8):]


def join(header, data: bytes) -> bytes:
    packed = msgpack.packb(header)
    return packed + bytes(-len(packed) % 8) + data


def changed(message, **fields_):
    header, data = split(encode(message, swarm="skyseg", sender="follower-2"))
    header.update(fields_)
    return join(header, data)


def changed_array(message, name, **fields_):
    header, data = split(encode(message, swarm="skyseg", sender="follower-2"))
    header["arrays"][name].update(fields_)
    return join(header, data)


def changed_body(message, **fields_):
    header, data = split(encode(message, swarm="skyseg", sender="follower-2"))
    header["body"].update(fields_)
    return join(header, data)


CASES = [
    ('int_bool', lambda: fields.as_int(True, 'n'),
     TypeError, 'n must be an integer, got bool'),
    ('int_type', lambda: fields.as_int(1.5, 'n'),
     TypeError, 'n must be an integer, got float'),
    ('int_low', lambda: fields.as_int(-1, 'n'),
     ValueError, 'n must be in [0, 9223372036854775807], got -1'),
    ('int_high', lambda: fields.as_int(11, 'n', minimum=2, maximum=10),
     ValueError, 'n must be in [2, 10], got 11'),
    ('float_bool', lambda: fields.as_float(np.bool_(False), 'x'),
     TypeError, 'x must be a number, got bool'),
    ('float_type', lambda: fields.as_float('1', 'x'),
     TypeError, 'x must be a number, got str'),
    ('float_nan', lambda: fields.as_float(math.nan, 'x'),
     ValueError, 'x must be finite, got nan'),
    ('float_low', lambda: fields.as_float(-0.5, 'x', minimum=0.0),
     ValueError, 'x must be in [0.0, inf], got -0.5'),
    ('float_high', lambda: fields.as_float(2, 'x', minimum=0.0, maximum=1.0),
     ValueError, 'x must be in [0.0, 1.0], got 2.0'),
    ('seq_type', lambda: fields.as_sequence({1, 2}, 's', 2),
     TypeError, 's must be a sequence of 2, got set'),
    ('seq_len', lambda: fields.as_sequence(np.array([1, 2, 3]), 's', 2),
     ValueError, 's must have 2 items, got 3'),
    ('text_type', lambda: fields.as_text(b'x', 't', max_chars=3),
     TypeError, 't must be a string, got bytes'),
    ('text_len', lambda: fields.as_text('abcd', 't', max_chars=3),
     ValueError, 't must have 1 to 3 characters, got 4'),
    ('array_type', lambda: fields.as_array([1], 'a', np.dtype('<i2'), 1),
     TypeError, 'a must be a numpy array, got list'),
    ('array_dtype', lambda: fields.as_array(np.zeros(2, '<i4'), 'a', np.dtype('<i2'), 1),
     TypeError, 'a must have dtype <i2, got <i4'),
    ('array_ndim', lambda: fields.as_array(np.zeros((2, 2), '<i2'), 'a', np.dtype('<i2'), 1),
     ValueError, 'a must be a non-empty 1-D array, got shape (2, 2)'),
    ('array_empty', lambda: fields.as_array(np.zeros(0, '<i2'), 'a', np.dtype('<i2'), 1),
     ValueError, 'a must be a non-empty 1-D array, got shape (0,)'),
    ('timings_type', lambda: result(timings_ms=[]),
     TypeError, 'timings_ms must be a dict, got list'),
    ('timings_count', lambda: result(timings_ms={f't{i}': 1.0 for i in range(33)}),
     ValueError, 'timings_ms has 33 entries, at most 32 allowed'),
    ('timings_key', lambda: result(timings_ms={'': 1.0}),
     ValueError, 'timings_ms key must have 1 to 64 characters, got 0'),
    ('timings_value', lambda: result(timings_ms={'a': -1.0}),
     ValueError, "timings_ms['a'] must be in [0.0, inf], got -1.0"),
    ('participants_type', lambda: request(participants='12'),
     TypeError, 'participants must be a sequence of follower ids, got str'),
    ('participants_count', lambda: request(participants=tuple(range(257))),
     ValueError, 'participants names 257 followers, at most 256 allowed'),
    ('participants_repeat', lambda: request(participants=(2, 2)),
     ValueError, 'participants (2, 2) repeats a follower'),
    ('participants_addressee', lambda: request(participants=(1, 3)),
     ValueError, 'participants (1, 3) do not include the addressee, follower 2'),
    ('participants_item', lambda: request(participants=(2, True)),
     TypeError, 'participants[1] must be an integer, got bool'),
    ('patch_grid', lambda: request(patch=(1, 2), grid=(2, 2)),
     ValueError, 'patch (1, 2) lies outside the 2x2 grid'),
    ('box_order', lambda: request(box=(0, 5, 6, 5)),
     ValueError, 'box (0, 5, 6, 5) must have x0 < x1 and y0 < y1'),
    ('gps_lat', lambda: request(box_gps=((90.5, 0.0),) * 4),
     ValueError, 'box_gps[0].lat must be in [-90.0, 90.0], got 90.5'),
    ('gps_lon', lambda: request(box_gps=((0.0, -180.5),) * 4),
     ValueError, 'box_gps[0].lon must be in [-180.0, 180.0], got -180.5'),
    ('result_shapes', lambda: result(labels=np.zeros((2, 3), np.int16), probabilities=np.zeros((3, 2), np.float32)),
     ValueError, 'labels (2, 3) and probabilities (3, 2) differ in shape'),
    ('bn_lengths', lambda: bnstats(variances=np.ones(7, np.float16)),
     ValueError, 'means (8) and variances (7) differ in length'),
    ('bn_fingerprint', lambda: bnstats(layout_fingerprint=''),
     ValueError, 'layout_fingerprint must have 1 to 128 characters, got 0'),
    ('capture_limit', lambda: round_trip(request(capture_hw=(5000, 600))),
     DecodeError, 'patch_request: capture_hw 5000x600 (HxW) exceeds the limit 4096x4096'),
    ('result_limit', lambda: round_trip(result(hw=(3, 5)), max_hw=(3, 4)),
     DecodeError, 'result: result 3x5 (HxW) exceeds the limit 3x4'),
    ('labels_low', lambda: round_trip(result(labels=np.full((4, 6), -2, np.int16))),
     DecodeError, 'result: labels contain -2, below 0'),
    ('labels_high', lambda: round_trip(result(labels=np.full((4, 6), 23, np.int16)), num_classes=23),
     DecodeError, 'result: labels contain 23, outside [0, 23)'),
    ('probabilities_nan', lambda: round_trip(result(probabilities=np.full((4, 6), np.nan, np.float32))),
     DecodeError, 'result: probabilities contain NaN'),
    ('probabilities_range', lambda: round_trip(result(probabilities=np.full((4, 6), 1.5, np.float32))),
     DecodeError, 'result: probabilities span [1.5, 1.5], outside [0, 1]'),
    ('bn_channel_limit', lambda: round_trip(bnstats(channels=2**20 + 1)),
     DecodeError, 'bnstats: 1048577 BN channels exceed the limit 1048576'),
    ('bn_fingerprint_local', lambda: round_trip(bnstats(), bn_fingerprint='other'),
     DecodeError, "bnstats: BN layout fingerprint 'fp' does not match the local model's 'other'"),
    ('bn_channels_local', lambda: round_trip(bnstats(), bn_channels=9),
     DecodeError, 'bnstats: 8 BN channels, the local model has 9'),
    ('bn_means', lambda: round_trip(bnstats(means=np.full(8, np.inf, np.float16))),
     DecodeError, 'bnstats: BN means contain NaN or infinity'),
    ('bn_variances', lambda: round_trip(bnstats(variances=np.full(8, np.nan, np.float16))),
     DecodeError, 'bnstats: BN variances contain NaN or infinity'),
    ('bn_negative', lambda: round_trip(bnstats(variances=np.full(8, -1.0, np.float16))),
     DecodeError, 'bnstats: BN variances contain negative values'),
    ('encode_swarm', lambda: encode(result(), swarm='', sender='n'),
     ValueError, 'swarm must have 1 to 128 characters, got 0'),
    ('encode_device_ms', lambda: encode(result(), swarm='s', sender='n', sent_device_ms=-1.0),
     ValueError, 'sent_device_ms must be in [0.0, inf], got -1.0'),
    ('payload_type', lambda: decode('text'),
     DecodeError, 'payload must be bytes, got str'),
    ('not_msgpack', lambda: decode(b'\xc1' + bytes(20)),
     DecodeError, 'header is not msgpack: FormatError: '),
    ('not_a_map', lambda: decode(msgpack.packb([1, 2])),
     DecodeError, 'header is a msgpack list, not a map'),
    ('truncated_header', lambda: decode(msgpack.packb({'a': 1})[:-1]),
     DecodeError, 'header is truncated or longer than 4096 bytes (3-byte payload)'),
    ('empty', lambda: decode(b''),
     DecodeError, 'header is truncated or longer than 4096 bytes (0-byte payload)'),
    ('padding_missing', lambda: decode(msgpack.packb({'a': 1})),
     DecodeError, 'payload ends inside the header padding (4 bytes)'),
    ('padding_not_zero', lambda: decode(msgpack.packb({'a': 1}) + b'\x01' + bytes(3)),
     DecodeError, 'header padding is not zero'),
    ('header_fields', lambda: decode(join({'a': 1}, b'')),
     DecodeError, "header: missing fields ['arrays', 'body', 'frame_id', 'msg_type', 'schema_version', 'sender', 'sent_device_ms', 'sent_wall_ns', 'swarm'], unknown fields ['a']"),
    ('header_extra', lambda: decode(changed(result(), extra=1)),
     DecodeError, "header: missing fields [], unknown fields ['extra']"),
    ('header_not_map', lambda: decode(join([1], b'')),
     DecodeError, 'header is a msgpack list, not a map'),
    ('schema', lambda: decode(changed(result(), schema_version=2)),
     DecodeError, 'unknown schema version 2 (this build reads 1)'),
    ('schema_bool', lambda: decode(changed(result(), schema_version=True)),
     DecodeError, 'unknown schema version True (this build reads 1)'),
    ('msg_type', lambda: decode(changed(result(), msg_type='telemetry')),
     DecodeError, "unknown message type 'telemetry'"),
    ('msg_type_int', lambda: decode(changed(result(), msg_type=3)),
     DecodeError, 'unknown message type 3'),
    ('expected_type', lambda: decode(encode(result(), swarm='s', sender='n'), expected_type=BnStats),
     DecodeError, 'expected a bnstats message, got result'),
    ('header_swarm', lambda: decode(changed(result(), swarm='')),
     DecodeError, 'header: swarm must have 1 to 128 characters, got 0'),
    ('header_sender', lambda: decode(changed(result(), sender='x' * 129)),
     DecodeError, 'header: sender must have 1 to 128 characters, got 129'),
    ('header_frame', lambda: decode(changed(result(), frame_id=-1)),
     DecodeError, 'header: frame_id must be in [0, 9223372036854775807], got -1'),
    ('header_wall', lambda: decode(changed(result(), sent_wall_ns=1.5)),
     DecodeError, 'header: sent_wall_ns must be an integer, got float'),
    ('header_device', lambda: decode(changed(result(), sent_device_ms=-2.0)),
     DecodeError, 'header: sent_device_ms must be in [0.0, inf], got -2.0'),
    ('arrays_not_map', lambda: decode(changed(result(), arrays=[])),
     DecodeError, 'arrays must be a map, got list'),
    ('arrays_keys', lambda: decode(changed(result(), arrays={'labels': {}})),
     DecodeError, "arrays: missing fields ['probabilities'], unknown fields []"),
    ('array_descriptor_keys', lambda: decode(changed_array(result(), 'labels', offset=None)),
     DecodeError, 'arrays.labels: offset must be an integer, got NoneType'),
    ('array_dtype_wire', lambda: decode(changed_array(result(), 'labels', dtype='<i4')),
     DecodeError, "arrays.labels: dtype '<i4', expected '<i2'"),
    ('array_shape_rank', lambda: decode(changed_array(result(), 'labels', shape=[4])),
     DecodeError, 'arrays.labels: shape must have 2 items, got 1'),
    ('array_shape_zero', lambda: decode(changed_array(result(), 'labels', shape=[0, 6])),
     DecodeError, 'arrays.labels: shape[0] must be in [1, 9223372036854775807], got 0'),
    ('array_offset_type', lambda: decode(changed_array(result(), 'labels', offset='0')),
     DecodeError, 'arrays.labels: offset must be an integer, got str'),
    ('array_nbytes_type', lambda: decode(changed_array(result(), 'labels', nbytes=-1)),
     DecodeError, 'arrays.labels: nbytes must be in [0, 9223372036854775807], got -1'),
    ('array_nbytes', lambda: decode(changed_array(result(), 'labels', nbytes=50)),
     DecodeError, 'arrays.labels: shape (4, 6) of <i2 is not 50 bytes'),
    ('array_align', lambda: decode(changed_array(result(), 'probabilities', offset=2)),
     DecodeError, 'arrays.probabilities: offset 2 is not aligned to 4 bytes'),
    ('array_gap', lambda: decode(changed_array(result(), 'labels', offset=104)),
     DecodeError, 'arrays.labels: starts at 104, expected 96 (gap or overlap)'),
    ('array_overlap', lambda: decode(changed_array(result(), 'labels', offset=0)),
     DecodeError, 'arrays.probabilities: starts at 0, expected 48 (gap or overlap)'),
    ('data_truncated', lambda: decode(encode(result(), swarm='s', sender='n')[:-2]),
     DecodeError, 'data section is truncated: 142 bytes, header describes 144'),
    ('data_trailing', lambda: decode(encode(result(), swarm='s', sender='n') + bytes(2)),
     DecodeError, 'data section is followed by trailing bytes: 146 bytes, header describes 144'),
    ('body_keys', lambda: decode(changed_body(result(), extra=1)),
     DecodeError, "result body: missing fields [], unknown fields ['extra']"),
    ('body_value', lambda: decode(changed_body(result(), patch=[1])),
     DecodeError, 'result: patch must have 2 items, got 1'),
    ('body_bn', lambda: decode(changed_body(bnstats(), layout_fingerprint='')),
     DecodeError, 'bnstats: layout_fingerprint must have 1 to 128 characters, got 0'),
    ('body_request', lambda: decode(changed_body(request(), grid=[0, 2])),
     DecodeError, 'patch_request: grid[0] must be in [1, 9223372036854775807], got 0'),
]


@pytest.mark.parametrize(("case", "call", "error", "message"), CASES, ids=[c[0] for c in CASES])
def test_every_rejection_says_exactly_what_was_wrong(case, call, error, message):
    with pytest.raises(Exception) as raised:
        call()
    assert type(raised.value) is error
    if case == "not_msgpack":  # msgpack's own wording after the prefix may change between versions
        assert str(raised.value).startswith(message)
    else:
        assert str(raised.value) == message


def test_more_exact_messages():
    def message(call):
        with pytest.raises(ValueError) as raised:
            call()
        return str(raised.value)

    assert message(lambda: encode(result(), swarm="s", sender="n" * 129)) == \
        "sender must have 1 to 128 characters, got 129"
    assert message(lambda: decode(changed(result(), extra=1, more=2))) == \
        "header: missing fields [], unknown fields ['extra', 'more']"
    int_key = msgpack.packb({1: "x"})
    assert message(lambda: decode(int_key + bytes(-len(int_key) % 8))).startswith("header is not msgpack: ValueError")


def test_a_header_of_exactly_the_limit_is_accepted(monkeypatch):
    from skyseg_edge.protocol import codec

    message = result()
    header, _ = split(encode(message, swarm="s", sender="n"))
    size = len(msgpack.packb(header))
    monkeypatch.setattr(codec, "MAX_HEADER_BYTES", size)
    assert decode(encode(message, swarm="s", sender="n")).message.hw == (4, 6)
    monkeypatch.setattr(codec, "MAX_HEADER_BYTES", size - 1)
    with pytest.raises(ValueError) as raised:
        encode(message, swarm="s", sender="n")
    assert str(raised.value) == f"header is {size} bytes, at most {size - 1} allowed"


def test_envelopes_are_frozen_and_compared_by_identity():
    import dataclasses

    payload = encode(request(), swarm="s", sender="leader")
    first, second = decode(payload), decode(payload)
    assert first.message == second.message and first != second and first == first
    assert first.sent_device_ms == 0.0  # the default stamp
    with pytest.raises(dataclasses.FrozenInstanceError):
        first.sender = "x"


def test_field_defaults_accept_every_finite_number_and_int64():
    assert fields.as_float(-1e300, "x") == -1e300 and fields.as_float(1e300, "x") == 1e300
    assert fields.as_float(np.float16(-2.5), "x") == -2.5 and fields.as_float(np.int8(-3), "x") == -3.0
    assert fields.as_int(0, "n") == 0 and fields.as_int(2**63 - 1, "n") == 2**63 - 1
    assert fields.as_int(np.int64(-4), "n", minimum=-5) == -4
    assert fields.as_sequence(np.array([1, 2]), "s", 2) == [1, 2]
    assert fields.as_text("x" * 3, "t", max_chars=3) == "xxx"


def test_request_integer_fields_are_named_in_their_errors():
    for name in ("frame_id", "follower_id", "scene_index"):
        with pytest.raises(ValueError) as raised:
            request(**{name: -1}, participants=())
        assert str(raised.value) == f"{name} must be in [0, 9223372036854775807], got -1"


def test_a_descriptor_with_a_missing_field_is_named():
    header, data = split(encode(result(), swarm="skyseg", sender="follower-2"))
    del header["arrays"]["labels"]["nbytes"]
    with pytest.raises(DecodeError) as raised:
        decode(join(header, data))
    assert str(raised.value) == "arrays.labels: missing fields ['nbytes'], unknown fields []"


def test_patch_requests_are_frozen():
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        request().frame_id = 3


@pytest.mark.parametrize(("make", "name", "bad", "expected"), [
    (result, "frame_id", -1, "frame_id must be in [0, 9223372036854775807], got -1"),
    (result, "follower_id", -1, "follower_id must be in [0, 9223372036854775807], got -1"),
    (result, "patch", (0, -1), "patch[1] must be in [0, 9223372036854775807], got -1"),
    (result, "labels", np.zeros((4, 6), np.int32), "labels must have dtype <i2, got <i4"),
    (result, "probabilities", np.zeros((4, 6), np.float64), "probabilities must have dtype <f4, got <f8"),
    (bnstats, "frame_id", -1, "frame_id must be in [0, 9223372036854775807], got -1"),
    (bnstats, "sender_id", -1, "sender_id must be in [0, 9223372036854775807], got -1"),
    (bnstats, "means", np.zeros(8, np.float32), "means must have dtype <f2, got <f4"),
    (bnstats, "variances", np.zeros(8, np.float32), "variances must have dtype <f2, got <f4"),
])
def test_result_and_bnstats_fields_are_named_in_their_errors(make, name, bad, expected):
    with pytest.raises((TypeError, ValueError)) as raised:
        make(**{name: bad})
    assert str(raised.value) == expected


def test_fields_are_canonical_plain_types():
    made = result(frame_id=np.int64(3), follower_id=np.uint8(1), patch=np.array([1, 0]),
                  timings_ms={"a_wall_ms": np.float32(2.5), "b_wall_ms": 3})
    assert (type(made.frame_id), type(made.follower_id), made.patch) == (int, int, (1, 0))
    assert made.timings_ms == {"a_wall_ms": 2.5, "b_wall_ms": 3.0}
    assert all(type(v) is float for v in made.timings_ms.values())
    stats = bnstats(frame_id=np.int32(4), sender_id=np.int64(2))
    assert (type(stats.frame_id), type(stats.sender_id)) == (int, int) and stats.sender_id == 2
    request_ = request(frame_id=np.int16(9))
    assert type(request_.frame_id) is int and request_.frame_id == 9


def test_results_and_bnstats_are_frozen_and_compared_by_identity():
    import dataclasses

    from skyseg_edge import protocol

    for make in (result, bnstats):
        first, second = make(), make()
        assert first == first and first != second
        with pytest.raises(dataclasses.FrozenInstanceError):
            first.frame_id = 1
    assert protocol.Message == PatchRequest | RefinementResult | BnStats | BnAggregate | BnCall
