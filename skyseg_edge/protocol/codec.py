"""Encode a message into one Zenoh payload and decode it back, checking everything.

Payload layout (docs/wire-format.md has it byte by byte):

    [msgpack map: the header][0-7 zero bytes to a multiple of 8][data section: the arrays]

The header names each array's dtype, shape, byte offset (relative to the data section) and byte
size. The data section holds the arrays back to back, little-endian, C order, largest item size
first, so every array starts at a multiple of its item size. Decoding builds the arrays with
`np.frombuffer` on the payload itself: no array is copied.

A result travels in the mission's wire (`--wire`): `paper` (the `result` message above) or
`compact` (a `result_compact` message whose one array is a zstd frame, `protocol/compact.py`);
`decode` gives the receiver a `RefinementResult` either way and says which wire it came in.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Iterator

import msgpack
import numpy as np

from skyseg_edge.protocol import contents
from skyseg_edge.protocol.compact import COMPACT_WIRE, PAPER_WIRE, WIRES, CompactResult
from skyseg_edge.protocol.fields import as_float, as_int, as_sequence, as_text
from skyseg_edge.protocol.messages import (
    MESSAGE_TYPES,
    BnAggregate,
    BnStats,
    Message,
    PatchRequest,
    RefinementResult,
)

#: Bumped on any change of the header fields, the body fields or the data layout.
SCHEMA_VERSION = 1
#: The data section starts at a multiple of this, so 8-byte items would be aligned too.
DATA_ALIGN_BYTES = 8
#: Largest header accepted; the result header the followers send (8 timings) is 571 bytes.
MAX_HEADER_BYTES = 4096
#: Longest swarm or sender name.
MAX_NAME_CHARS = 128
#: Default largest (height, width) of a result or a requested capture.
DEFAULT_MAX_HW = (4096, 4096)

HEADER_FIELDS = frozenset(
    {
        "schema_version",
        "msg_type",
        "swarm",
        "sender",
        "frame_id",
        "sent_wall_ns",
        "sent_device_ms",
        "body",
        "arrays",
    }
)
ARRAY_FIELDS = frozenset({"dtype", "shape", "offset", "nbytes"})

#: What travels: a message, or the compact wire form of a result.
WireForm = Message | CompactResult
#: Wire forms by their `msg_type`.
WIRE_FORMS: dict[str, type[WireForm]] = {**MESSAGE_TYPES, CompactResult.MSG_TYPE: CompactResult}


class DecodeError(ValueError):
    """A payload that is not a valid message of this schema; the message says what was wrong.

    `reason` names the kind of fault in counters: `wire` (not a valid message: the codec's
    checks) unless a check against the mission (`nodes/admission.py`) names the field.
    """

    def __init__(self, message: str, reason: str = "wire") -> None:
        super().__init__(message)
        self.reason = reason


@dataclasses.dataclass(frozen=True, eq=False)
class Envelope:
    """A decoded payload: the header's common fields and the message.

    `payload_bytes` is the whole payload (header included), `data_bytes` the arrays only (of a
    compact result, its zstd frame). `wire` is the wire the message came in (`compact.WIRES`).
    """

    swarm: str
    sender: str
    sent_wall_ns: int
    sent_device_ms: float
    payload_bytes: int
    data_bytes: int
    message: Message
    wire: str = PAPER_WIRE


def _body_fields(cls: type[WireForm]) -> list[str]:
    """Fields that travel in the header's `body`: all but `frame_id` and the arrays."""
    return [f.name for f in dataclasses.fields(cls) if f.name != "frame_id" and f.name not in cls.ARRAYS]


def wire_form(message: WireForm, wire: str = PAPER_WIRE) -> WireForm:
    """What `message` travels as in `wire`: a result in the compact wire becomes its
    `CompactResult` (compressed here, once); everything else travels as it is."""
    if wire not in WIRES:
        raise ValueError(f"unknown wire {wire!r}; valid: {', '.join(WIRES)}")
    if wire != PAPER_WIRE and isinstance(message, RefinementResult):
        return CompactResult.from_result(message)
    return message


def _packed_header(message: WireForm, arrays: list[np.ndarray], *, swarm: str, sender: str,
                   sent_device_ms: float, sent_wall_ns: int) -> bytes:
    descriptors = {}
    offset = 0
    for name, array in zip(message.ARRAYS, arrays):
        descriptors[name] = {
            "dtype": array.dtype.str,
            "shape": list(array.shape),
            "offset": offset,
            "nbytes": array.nbytes,
        }
        offset += array.nbytes
    header = {
        "schema_version": SCHEMA_VERSION,
        "msg_type": message.MSG_TYPE,
        "swarm": as_text(swarm, "swarm", max_chars=MAX_NAME_CHARS),
        "sender": as_text(sender, "sender", max_chars=MAX_NAME_CHARS),
        "frame_id": message.frame_id,
        "sent_wall_ns": sent_wall_ns,
        "sent_device_ms": as_float(sent_device_ms, "sent_device_ms", minimum=0.0),
        "body": {name: getattr(message, name) for name in _body_fields(type(message))},
        "arrays": descriptors,
    }
    packed = msgpack.packb(header)
    if len(packed) > MAX_HEADER_BYTES:
        raise ValueError(f"header is {len(packed)} bytes, at most {MAX_HEADER_BYTES} allowed")
    return packed + bytes(-len(packed) % DATA_ALIGN_BYTES)


def encode(message: WireForm, *, swarm: str, sender: str, sent_device_ms: float = 0.0,
           sent_wall_ns: int | None = None, wire: str = PAPER_WIRE) -> bytes:
    """One payload for `message`, sent by `sender` in `swarm`, stamped with `sent_wall_ns` on the
    wall clock (default: now) and `sent_device_ms` on the emulated device clock; a result in
    `wire` (a wire form from `wire_form` travels as it is)."""
    message = wire_form(message, wire)
    arrays = [np.ascontiguousarray(getattr(message, name)) for name in message.ARRAYS]
    header = _packed_header(message, arrays, swarm=swarm, sender=sender, sent_device_ms=sent_device_ms,
                            sent_wall_ns=time.time_ns() if sent_wall_ns is None else sent_wall_ns)
    return b"".join([header, *(array.data for array in arrays)])


def encoded_size(message: WireForm, *, swarm: str, sender: str, wire: str = PAPER_WIRE) -> int:
    """The payload bytes `encode` will produce, without building the payload. The size does not
    depend on the timestamps (msgpack writes both as fixed-width 9-byte numbers). A compact
    result is compressed to know its size: pass its `wire_form` to both to compress it once."""
    message = wire_form(message, wire)
    arrays = [np.ascontiguousarray(getattr(message, name)) for name in message.ARRAYS]
    header = _packed_header(message, arrays, swarm=swarm, sender=sender, sent_device_ms=0.0, sent_wall_ns=time.time_ns())
    return len(header) + sum(array.nbytes for array in arrays)


@contextlib.contextmanager
def _as_decode_error(context: str) -> Iterator[None]:
    """Re-raise a field's TypeError/ValueError as a DecodeError naming `context`."""
    try:
        yield
    except DecodeError:
        raise
    except (TypeError, ValueError) as error:
        raise DecodeError(f"{context}: {error}") from None


def _read_header(payload: memoryview) -> tuple[dict, int]:
    """The header map and the offset where the data section starts."""
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=True, max_buffer_size=MAX_HEADER_BYTES)
    unpacker.feed(payload[:MAX_HEADER_BYTES])
    try:
        header = unpacker.unpack()
    except msgpack.OutOfData:
        raise DecodeError(
            f"header is truncated or longer than {MAX_HEADER_BYTES} bytes ({len(payload)}-byte payload)"
        ) from None
    except Exception as error:  # msgpack raises several unrelated types on malformed input
        raise DecodeError(f"header is not msgpack: {type(error).__name__}: {error}") from None
    if not isinstance(header, dict):
        raise DecodeError(f"header is a msgpack {type(header).__name__}, not a map")
    header_end = unpacker.tell()
    data_start = header_end + (-header_end % DATA_ALIGN_BYTES)
    if data_start > len(payload):
        raise DecodeError(f"payload ends inside the header padding ({len(payload)} bytes)")
    if any(payload[header_end:data_start]):
        raise DecodeError("header padding is not zero")
    return header, data_start


def _check_keys(mapping: object, expected: frozenset[str] | set[str], what: str) -> dict:
    if not isinstance(mapping, dict):
        raise DecodeError(f"{what} must be a map, got {type(mapping).__name__}")
    missing = sorted(expected - mapping.keys())
    unknown = sorted(map(repr, mapping.keys() - expected))
    if missing or unknown:
        raise DecodeError(f"{what}: missing fields {missing}, unknown fields [{', '.join(unknown)}]")
    return mapping


def _message_class(header: dict, expected_type: type[Message] | None, wire: str | None) -> type[WireForm]:
    version = header["schema_version"]
    if type(version) is not int or version != SCHEMA_VERSION:
        raise DecodeError(f"unknown schema version {version!r} (this build reads {SCHEMA_VERSION})")
    msg_type = header["msg_type"]
    if not isinstance(msg_type, str) or msg_type not in WIRE_FORMS:
        raise DecodeError(f"unknown message type {msg_type!r}")
    cls = WIRE_FORMS[msg_type]
    message_class = getattr(cls, "MESSAGE", cls)
    if expected_type is not None and message_class is not expected_type:
        raise DecodeError(f"expected a {expected_type.MSG_TYPE} message, got {msg_type}")
    if wire is not None and message_class is RefinementResult and _wire_of(cls) != wire:
        raise DecodeError(f"a result in the {_wire_of(cls)} wire; this mission's results travel in the {wire} wire",
                          reason="result_wire")
    return cls


def _wire_of(cls: type[WireForm]) -> str:
    return COMPACT_WIRE if cls is CompactResult else PAPER_WIRE


def _array_views(
    cls: type[WireForm],
    descriptors: object,
    payload: bytes | bytearray,
    data_start: int,
) -> dict[str, np.ndarray]:
    """Zero-copy views of the arrays described in the header, checked against the data."""
    _check_keys(descriptors, set(cls.ARRAYS), "arrays")
    data_bytes = len(payload) - data_start
    layout = []
    for name, (dtype, ndim) in cls.ARRAYS.items():
        descriptor = _check_keys(descriptors[name], ARRAY_FIELDS, f"arrays.{name}")
        if descriptor["dtype"] != dtype.str:
            raise DecodeError(f"arrays.{name}: dtype {descriptor['dtype']!r}, expected {dtype.str!r}")
        with _as_decode_error(f"arrays.{name}"):
            sizes = as_sequence(descriptor["shape"], "shape", ndim)
            shape = tuple(as_int(n, f"shape[{i}]", minimum=1) for i, n in enumerate(sizes))
            offset = as_int(descriptor["offset"], "offset")
            nbytes = as_int(descriptor["nbytes"], "nbytes")
        if nbytes != math.prod(shape) * dtype.itemsize:
            raise DecodeError(f"arrays.{name}: shape {shape} of {dtype.str} is not {nbytes} bytes")
        if offset % dtype.itemsize:
            raise DecodeError(f"arrays.{name}: offset {offset} is not aligned to {dtype.itemsize} bytes")
        layout.append((offset, nbytes, name, dtype, shape))
    layout.sort()
    end = 0
    for offset, nbytes, name, _, _ in layout:
        if offset != end:
            raise DecodeError(f"arrays.{name}: starts at {offset}, expected {end} (gap or overlap)")
        end = offset + nbytes
    if end != data_bytes:
        problem = "truncated" if data_bytes < end else "followed by trailing bytes"
        raise DecodeError(f"data section is {problem}: {data_bytes} bytes, header describes {end}")
    return {
        name: np.frombuffer(payload, dtype, math.prod(shape), data_start + offset).reshape(shape)
        for offset, _, name, dtype, shape in layout
    }


def decode(
    payload: bytes | bytearray,
    *,
    expected_type: type[Message] | None = None,
    num_classes: int | None = None,
    bn_fingerprint: str | None = None,
    bn_channels: int | None = None,
    max_hw: tuple[int, int] = DEFAULT_MAX_HW,
    wire: str | None = None,
) -> Envelope:
    """The message in `payload`, fully checked; raises `DecodeError` and nothing else.

    `expected_type` rejects other message types (a compact result is a `RefinementResult`).
    `num_classes` bounds result labels to [0, num_classes). `bn_fingerprint` and `bn_channels`
    must match a BnStats' layout when given. `max_hw` = (height, width) bounds results and
    requested captures. `wire` (`compact.WIRES`), when given, refuses a result in another wire
    (reason `result_wire`). The returned arrays of a paper message are read-only views on
    `payload` (writable if `payload` is a bytearray); a compact result's are new arrays.
    """
    if not isinstance(payload, (bytes, bytearray)):
        raise DecodeError(f"payload must be bytes, got {type(payload).__name__}")
    header, data_start = _read_header(memoryview(payload))
    _check_keys(header, HEADER_FIELDS, "header")
    cls = _message_class(header, expected_type, wire)
    with _as_decode_error("header"):
        swarm = as_text(header["swarm"], "swarm", max_chars=MAX_NAME_CHARS)
        sender = as_text(header["sender"], "sender", max_chars=MAX_NAME_CHARS)
        frame_id = as_int(header["frame_id"], "frame_id")
        sent_wall_ns = as_int(header["sent_wall_ns"], "sent_wall_ns")
        sent_device_ms = as_float(header["sent_device_ms"], "sent_device_ms", minimum=0.0)
    arrays = _array_views(cls, header["arrays"], payload, data_start)
    body = _check_keys(header["body"], set(_body_fields(cls)), f"{cls.MSG_TYPE} body")
    with _as_decode_error(f"{cls.MSG_TYPE}"):
        form = cls(frame_id=frame_id, **body, **arrays)
        message = _expanded(form, max_hw)
        _check_contents(
            message,
            num_classes=num_classes,
            bn_fingerprint=bn_fingerprint,
            bn_channels=bn_channels,
            max_hw=max_hw,
        )
    return Envelope(
        swarm=swarm,
        sender=sender,
        sent_wall_ns=sent_wall_ns,
        sent_device_ms=sent_device_ms,
        payload_bytes=len(payload),
        data_bytes=form.data_bytes,
        message=message,
        wire=_wire_of(cls),
    )


def _expanded(form: WireForm, max_hw: tuple[int, int]) -> Message:
    """The message a wire form carries; a compact result's size is checked before it is
    decompressed."""
    if isinstance(form, CompactResult):
        contents.check_hw(form.hw, "result", max_hw)
        return form.to_result()
    return form


def _check_contents(
    message: Message,
    *,
    num_classes: int | None,
    bn_fingerprint: str | None,
    bn_channels: int | None,
    max_hw: tuple[int, int],
) -> None:
    if isinstance(message, PatchRequest):
        contents.check_patch_request(message, max_hw=max_hw)
    elif isinstance(message, RefinementResult):
        contents.check_result(message, num_classes=num_classes, max_hw=max_hw)
    elif isinstance(message, (BnStats, BnAggregate)):
        contents.check_bnstats(message, fingerprint=bn_fingerprint, channels=bn_channels)
