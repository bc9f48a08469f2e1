"""What a recording's channels declare: the wire schemas (from `protocol`) and the viewer
schemas (Foxglove's well-known ones, JSON-encoded), and the topic names.

Wire channels carry every payload exactly as it travelled. Their schema is named after the
message class (`skyseg.RefinementResult`), encoded `skyseg-wire`, and its data is a JSON
description built from the codec's own constants: the layout, the header fields, the body
fields and the arrays with their dtypes, and where the byte-by-byte description is
(docs/wire-format.md, section 1). A reader in any language decodes a message from that page.

Viewer channels use Foxglove's well-known schemas with JSON encoding (`foxglove.CompressedImage`,
`foxglove.ImageAnnotations`), so Foxglove shows them without plug-ins; bytes are base64 in JSON,
timestamps `{"sec", "nsec"}`, enums their numbers. The per-stage timings and link bytes have no
well-known schema: `skyseg.FrameTimings` is a plain JSON schema (Foxglove's Plot and Raw
Message panels read any JSON channel), and so is `skyseg.RadioBusy`, the busy fraction of the
leader's radio channels per frame.
"""

from __future__ import annotations

import dataclasses
import json

from skyseg_edge.protocol import MESSAGE_TYPES, SCHEMA_VERSION
from skyseg_edge.protocol.codec import DATA_ALIGN_BYTES, HEADER_FIELDS, MAX_HEADER_BYTES

#: The schema and message encoding of the wire channels.
WIRE_ENCODING = "skyseg-wire"
#: Channel metadata `direction` of a wire channel: what the recording node did with the payload.
SENT, RECEIVED = "sent", "received"
#: Viewer topics (the leader's recording only).
IMAGE_TOPIC = "/leader/image"
COARSE_TOPIC = "/leader/coarse"
FUSED_TOPIC = "/leader/fused"
CELLS_TOPIC = "/leader/cells"
TIMINGS_TOPIC = "/leader/timings"
RADIO_TOPIC = "/leader/radio"
#: The name of the mission's metadata record.
MISSION_METADATA = "skyseg.mission"

_MESSAGE_CLASSES = dict(MESSAGE_TYPES)
#: Schema name of each message type's wire channel.
WIRE_SCHEMA_NAMES = {msg_type: f"skyseg.{cls.__name__}" for msg_type, cls in _MESSAGE_CLASSES.items()}


def wire_schema(msg_type: str) -> bytes:
    """The JSON description of `msg_type`'s payload (module docstring)."""
    cls = _MESSAGE_CLASSES[msg_type]
    body = [f.name for f in dataclasses.fields(cls) if f.name != "frame_id" and f.name not in cls.ARRAYS]
    return json.dumps({
        "spec": "docs/wire-format.md, section 1 (skyseg-edge)",
        "layout": f"one msgpack map (the header, at most {MAX_HEADER_BYTES} bytes), 0x00 padding to a "
                  f"multiple of {DATA_ALIGN_BYTES}, then the data section: the arrays raw, little-endian, "
                  "C order, back to back in the order below; offsets in the header are relative to the "
                  "data section",
        "schema_version": SCHEMA_VERSION,
        "msg_type": msg_type,
        "header_fields": sorted(HEADER_FIELDS),
        "body_fields": body,
        "arrays": [{"name": name, "dtype": dtype.str, "ndim": ndim} for name, (dtype, ndim) in cls.ARRAYS.items()],
    }, indent=1).encode()


_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0}}}
_COLOR = {"type": "object", "properties": {c: {"type": "number"} for c in "rgba"}}
_POINT2 = {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}}}

#: Foxglove's well-known schemas, the fields this recording writes (Foxglove's names and types).
COMPRESSED_IMAGE = {
    "title": "foxglove.CompressedImage", "description": "A compressed image", "type": "object",
    "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                   "data": {"type": "string", "contentEncoding": "base64"},
                   "format": {"type": "string", "description": "png (the maps) or jpeg (the capture)"}},
}
IMAGE_ANNOTATIONS = {
    "title": "foxglove.ImageAnnotations", "description": "Array of annotations for a 2D image", "type": "object",
    "properties": {
        "circles": {"type": "array", "items": {"type": "object"}},
        "points": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "type": {"type": "integer", "description": "2: LINE_LOOP"},
            "points": {"type": "array", "items": _POINT2}, "outline_color": _COLOR,
            "outline_colors": {"type": "array", "items": _COLOR}, "fill_color": _COLOR,
            "thickness": {"type": "number"}}}},
        "texts": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "position": _POINT2, "text": {"type": "string"}, "font_size": {"type": "number"},
            "text_color": _COLOR, "background_color": _COLOR}}},
    },
}
_STAGE_TIME = {"type": "object", "properties": {"stage": {"type": "string"}, "wall_ms": {"type": "number"},
                                                "device_ms": {"type": "number"}}}
_LINK_BYTES = {"type": "object", "properties": {"link": {"type": "string"}, "direction": {"type": "string"},
                                                "messages": {"type": "integer"}, "payload_bytes": {"type": "integer"}}}
FRAME_TIMINGS = {
    "title": "skyseg.FrameTimings", "type": "object",
    "description": "One frame of the leader: every stage on the wall and the device clock, and the bytes of "
                   "every link the leader used since the frame before (its frame record's leader_bytes)",
    "properties": {"frame": {"type": "integer"}, "scene_index": {"type": "integer"},
                   "degraded": {"type": "boolean"}, "miou": {"type": "number"},
                   "followers_alive": {"type": "array", "items": {"type": "integer"}},
                   "stages": {"type": "array", "items": _STAGE_TIME},
                   "links": {"type": "array", "items": _LINK_BYTES}},
}
_CHANNEL_BUSY = {"type": "object", "properties": {
    "channel": {"type": "string", "description": "a link (follower-1->leader), radio <node> or swarm channel"},
    "busy_ms": {"type": "number", "description": "device ms on the air inside the window"},
    "busy_fraction": {"type": "number", "minimum": 0, "maximum": 1, "description": "busy_ms / window_device_ms"}}}
RADIO_BUSY = {
    "title": "skyseg.RadioBusy", "type": "object",
    "description": "How busy each of the leader's radio channels was since the frame before, on the device clock "
                   "(its frame record's radio; skyseg_edge/emulation/airtime.py)",
    "properties": {"frame": {"type": "integer"}, "link_profile": {"type": "string"},
                   "window_device_ms": {"type": "number"}, "channels": {"type": "array", "items": _CHANNEL_BUSY}},
}
#: Viewer topic -> its schema.
VIEWER_SCHEMAS = {IMAGE_TOPIC: COMPRESSED_IMAGE, COARSE_TOPIC: COMPRESSED_IMAGE, FUSED_TOPIC: COMPRESSED_IMAGE,
                  CELLS_TOPIC: IMAGE_ANNOTATIONS, TIMINGS_TOPIC: FRAME_TIMINGS, RADIO_TOPIC: RADIO_BUSY}
#: PointsAnnotationType.LINE_LOOP in Foxglove's schema.
LINE_LOOP = 2
