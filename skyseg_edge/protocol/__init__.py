"""Wire format: PatchRequest, RefinementResult, BnStats, BnAggregate and BnCall; `encode` / `decode` with validation.

    payload = encode(message, swarm="skyseg", sender="follower-2", sent_device_ms=...)
    envelope = decode(payload, expected_type=RefinementResult, num_classes=23)
    envelope.message.labels  # int16 (H, W), a read-only view on `payload`

A result travels in one of two wires (`WIRES`): the paper's, or the compact one
(`encode(result, ..., wire="compact")`, `protocol/compact.py`).

The byte layout is in docs/wire-format.md.
"""

from skyseg_edge.protocol.codec import (
    DEFAULT_MAX_HW,
    SCHEMA_VERSION,
    DecodeError,
    Envelope,
    decode,
    encode,
    encoded_size,
    wire_form,
)
from skyseg_edge.protocol.compact import COMPACT_WIRE, PAPER_WIRE, WIRES, CompactResult, received_maps
from skyseg_edge.protocol.contents import MAX_BN_CHANNELS
from skyseg_edge.protocol.messages import (
    BN_BYTES_PER_CHANNEL,
    MESSAGE_TYPES,
    PAPER_BN_CHANNELS,
    PAPER_BNSTATS_BYTES,
    PAPER_RESULT_BYTES,
    RESULT_BYTES_PER_PIXEL,
    BnAggregate,
    BnCall,
    BnStats,
    Message,
    PatchRequest,
    RefinementResult,
)

__all__ = [
    "BN_BYTES_PER_CHANNEL",
    "COMPACT_WIRE",
    "DEFAULT_MAX_HW",
    "MAX_BN_CHANNELS",
    "MESSAGE_TYPES",
    "PAPER_BN_CHANNELS",
    "PAPER_BNSTATS_BYTES",
    "PAPER_RESULT_BYTES",
    "PAPER_WIRE",
    "RESULT_BYTES_PER_PIXEL",
    "SCHEMA_VERSION",
    "WIRES",
    "BnAggregate",
    "BnCall",
    "BnStats",
    "CompactResult",
    "DecodeError",
    "Envelope",
    "Message",
    "PatchRequest",
    "RefinementResult",
    "decode",
    "encode",
    "encoded_size",
    "received_maps",
    "wire_form",
]
