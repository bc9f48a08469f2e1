"""The compact result encoding (`--wire compact`): uint8 labels and 4-bit confidence, one zstd frame.

The paper's result is H*W*6 data bytes (int16 labels + float32 probabilities: 1,440,000 at
600x400). The compact form keeps the labels exactly and the confidence the leader's probability
fusion compares in 4 bits (the fused L-3F mIoU moved by -0.38 to +0.22 points per weather, 0.01
on the corrupted mean: docs/evaluation.md), and lets zstd remove the redundancy of a
segmentation map (long runs of one class):

    block = labels (H*W bytes, uint8, C order) || confidence (ceil(H*W / 2) bytes)

- labels: the class id, uint8, so at most 256 classes (`MAX_COMPACT_CLASSES`);
- confidence: the probability p of the chosen class in one of 16 bins, `q = min(floor(16 p), 15)`;
  two bins per byte, pixel 2k in the low nibble and pixel 2k+1 in the high nibble; with an odd
  pixel count the last byte's high nibble is 0;
- the block is compressed as one zstd frame (level `ZSTD_LEVEL`, content size written, no
  checksum, no dictionary): the data section of a `result_compact` message.

Alternatives measured on the three results of `ZSTD_LEVEL`'s comment did not help: the confidence plane as the
difference of each bin from its left neighbour (-0.2% to +4%) or from the one above (+5% to
+10%), lz4 at level 9 in place of zstd (+5% to +8% on the whole frame).

The receiver turns the bins back into the bin midpoint, `p' = (q + 0.5) / 16` (so |p' - p| <= 1/32),
and the leader fuses those as it fuses the paper's float32 probabilities (`fusion.py`).

Decoding is as strict as the paper format's (`decompress_maps`): the frame must declare exactly
the block size the header's (H, W) implies (a frame that would decompress to more is refused
before a byte is decompressed: no zip bomb), use no dictionary and a window of at most
`MAX_WINDOW_BYTES`, decompress to exactly that size with nothing after the frame, and carry a zero
padding nibble. Class ids are checked against the class count by `contents.check_result`, as the
paper's are. Each failure raises `ValueError` naming it; `codec.decode` makes it a `DecodeError`.

Sizes and encode + decode times of real results: `python -m bench volume` (docs/benchmarks.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import zstandard

from skyseg_edge.protocol.fields import as_array, as_int, as_int_tuple
from skyseg_edge.protocol.messages import LABEL_DTYPE, PROBABILITY_DTYPE, RefinementResult, _set, _timings

#: The wire of the paper's result (int16 + float32 per pixel) and of this module's.
PAPER_WIRE = "paper"
COMPACT_WIRE = "compact"
WIRES = (PAPER_WIRE, COMPACT_WIRE)

#: Confidence bits per pixel and the bins they name: 16 bins of width 1/16 over [0, 1].
CONFIDENCE_BITS = 4
CONFIDENCE_BINS = 1 << CONFIDENCE_BITS
#: Class ids travel as uint8.
MAX_COMPACT_CLASSES = 256
#: zstd level of the sender. Three 600x400 results of the shipped follower (the first scene's
#: cells), compressed here: level 1 56-61 KB in 1.7 ms, level 3 (zstd's default) 56-62 KB in
#: 4.3 ms, level 9 50-56 KB in 31 ms, level 19 43-49 KB in 1.06 s. Level 1 is the smallest of the
#: fast ones; the confidence plane is two thirds of the frame (labels alone ~20 KB).
ZSTD_LEVEL = 1
#: Largest zstd window a receiver accepts: it bounds the decoder's memory whatever a frame says.
MAX_WINDOW_BYTES = 1 << 23

COMPACT_DTYPE = np.dtype("|u1")

_COMPRESSOR = zstandard.ZstdCompressor(level=ZSTD_LEVEL, write_content_size=True, write_checksum=False)


def block_bytes(hw: tuple[int, int]) -> int:
    """Decompressed bytes of an (H, W) result: H*W labels + ceil(H*W / 2) confidence bytes."""
    pixels = hw[0] * hw[1]
    return pixels + (pixels + 1) // 2


def max_frame_bytes(hw: tuple[int, int]) -> int:
    """The largest zstd frame of an (H, W) result: zstd's ZSTD_COMPRESSBOUND of its block."""
    raw = block_bytes(hw)
    return raw + (raw >> 8) + ((128 * 1024 - raw) >> 11 if raw < 128 * 1024 else 0)


def quantise_confidence(probabilities: np.ndarray) -> np.ndarray:
    """float32 (H, W) in [0, 1] -> uint8 (H, W) bins in [0, 15]: min(floor(16 p), 15)."""
    bins = np.floor(probabilities * np.float32(CONFIDENCE_BINS))
    return np.clip(bins, 0, CONFIDENCE_BINS - 1).astype(np.uint8)


def dequantise_confidence(bins: np.ndarray) -> np.ndarray:
    """uint8 (H, W) bins -> float32 (H, W) bin midpoints (q + 0.5) / 16."""
    return ((bins.astype(np.float32) + np.float32(0.5)) / np.float32(CONFIDENCE_BINS)).astype(PROBABILITY_DTYPE)


def _pack_nibbles(bins: np.ndarray) -> np.ndarray:
    """uint8 (N,) values < 16 -> uint8 (ceil(N/2),): element 2k low nibble, 2k+1 high nibble."""
    if bins.size % 2:
        bins = np.append(bins, np.uint8(0))
    pairs = bins.reshape(-1, 2)
    return pairs[:, 0] | (pairs[:, 1] << 4)


def _unpack_nibbles(packed: np.ndarray, count: int) -> np.ndarray:
    """The inverse of `_pack_nibbles` for `count` values; ValueError if the padding nibble is not 0."""
    if count % 2 and packed[-1] >> 4:
        raise ValueError("the confidence padding nibble is not 0")
    bins = np.empty(packed.size * 2, dtype=np.uint8)
    bins[0::2] = packed & 0x0F
    bins[1::2] = packed >> 4
    return bins[:count]


def compress_maps(labels: np.ndarray, probabilities: np.ndarray) -> bytes:
    """int16 (H, W) class ids in [0, 256) and float32 (H, W) probabilities -> one zstd frame."""
    low, high = int(labels.min()), int(labels.max())
    if low < 0 or high >= MAX_COMPACT_CLASSES:
        raise ValueError(f"labels span [{low}, {high}]: the compact wire carries class ids 0..{MAX_COMPACT_CLASSES - 1}")
    block = np.concatenate([labels.astype(np.uint8).ravel(), _pack_nibbles(quantise_confidence(probabilities).ravel())])
    return _COMPRESSOR.compress(block.data)


def decompress_maps(frame: bytes | np.ndarray, hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """One zstd frame -> int16 (H, W) labels and float32 (H, W) bin-midpoint probabilities.

    ValueError for a frame that does not declare exactly `block_bytes(hw)`, needs a dictionary or
    a window over `MAX_WINDOW_BYTES`, is corrupt or truncated, is followed by other bytes, or whose
    padding nibble is not 0 (module docstring)."""
    frame = bytes(frame)
    expected = block_bytes(hw)
    try:
        declared = zstandard.frame_content_size(frame)
        parameters = zstandard.get_frame_parameters(frame)
    except zstandard.ZstdError as error:
        raise ValueError(f"not a zstd frame: {error}") from None
    if declared != expected:
        said = "no size" if declared < 0 else f"{declared} bytes"
        raise ValueError(f"the zstd frame declares {said}, a {hw[0]}x{hw[1]} result is {expected}")
    if parameters.dict_id != 0:
        raise ValueError(f"the zstd frame needs dictionary {parameters.dict_id}")
    decompressor = zstandard.ZstdDecompressor(max_window_size=MAX_WINDOW_BYTES).decompressobj()
    try:
        block = decompressor.decompress(frame)
    except zstandard.ZstdError as error:
        raise ValueError(f"the zstd frame does not decompress: {error}") from None
    if not decompressor.eof or len(block) != expected:
        raise ValueError(f"the zstd frame is truncated: {len(block)} of {expected} bytes")
    if decompressor.unused_data:
        raise ValueError(f"{len(decompressor.unused_data)} bytes follow the zstd frame")
    pixels = hw[0] * hw[1]
    data = np.frombuffer(block, dtype=np.uint8)
    labels = data[:pixels].astype(LABEL_DTYPE).reshape(hw)
    bins = _unpack_nibbles(data[pixels:], pixels).reshape(hw)
    return labels, dequantise_confidence(bins)


def received_maps(labels: np.ndarray, probabilities: np.ndarray, wire: str) -> tuple[np.ndarray, np.ndarray]:
    """The (labels, probabilities) (H, W) a leader fuses when a follower sends these in `wire`:
    the same arrays in the paper's wire, the compact wire's round trip in the compact one (the
    in-process pipeline and the evaluator fuse what a swarm's leader would)."""
    if wire not in WIRES:
        raise ValueError(f"unknown wire {wire!r}; valid: {', '.join(WIRES)}")
    if wire == PAPER_WIRE:
        return labels, probabilities
    return decompress_maps(compress_maps(labels, probabilities), labels.shape)


@dataclass(frozen=True, eq=False)
class CompactResult:
    """The wire form of a `RefinementResult` under `--wire compact` (msg_type `result_compact`).

    `hw` = (height, width) of the maps; `frame` uint8 (N,) is the zstd frame of the module
    docstring, N bytes on the wire. Built by `from_result` on the sender; `to_result` gives the
    receiver the `RefinementResult` the leader fuses (labels int16, bin-midpoint probabilities).
    """

    MSG_TYPE: ClassVar[str] = "result_compact"
    #: The message this form carries: what `decode(expected_type=...)` names.
    MESSAGE: ClassVar[type] = RefinementResult
    ARRAYS: ClassVar[dict[str, tuple[np.dtype, int]]] = {"frame": (COMPACT_DTYPE, 1)}

    frame_id: int
    follower_id: int
    patch: tuple[int, int]
    hw: tuple[int, int]
    frame: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _set(self, "frame_id", as_int(self.frame_id, "frame_id"))
        _set(self, "follower_id", as_int(self.follower_id, "follower_id"))
        _set(self, "patch", as_int_tuple(self.patch, "patch", 2))
        _set(self, "hw", as_int_tuple(self.hw, "hw", 2, minimum=1))
        as_array(self.frame, "frame", COMPACT_DTYPE, 1)
        _set(self, "timings_ms", _timings(self.timings_ms))

    @classmethod
    def from_result(cls, result: RefinementResult) -> CompactResult:
        frame = np.frombuffer(compress_maps(result.labels, result.probabilities), dtype=COMPACT_DTYPE)
        return cls(frame_id=result.frame_id, follower_id=result.follower_id, patch=result.patch,
                   hw=result.hw, frame=frame, timings_ms=result.timings_ms)

    def to_result(self) -> RefinementResult:
        labels, probabilities = decompress_maps(self.frame, self.hw)
        return RefinementResult(frame_id=self.frame_id, follower_id=self.follower_id, patch=self.patch,
                                labels=labels, probabilities=probabilities, timings_ms=self.timings_ms)

    @property
    def data_bytes(self) -> int:
        """Bytes on the wire: the zstd frame."""
        return self.frame.nbytes
