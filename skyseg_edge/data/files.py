"""Image files without decoding them: header sizes of PNG and JPEG, and palette PNG label maps.

Reading a 6000x4000 JPEG takes a good part of a second, so data sets check every file's header at
open time (size, kind) and decode images only when a scene is asked for. OpenCV cannot write an
indexed (palette) PNG, which is what label maps should be: one byte per pixel that any viewer
shows in colour, so `write_label_png` writes one with the standard library.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: PNG colour types (PNG specification, IHDR): 0 grey, 2 RGB, 3 palette, 4 grey+alpha, 6 RGBA.
PNG_PALETTE = 3
#: JPEG start-of-frame markers (ITU T.81 table B.1): SOF0-3, 5-7, 9-11, 13-15.
JPEG_SOF_MARKERS = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
#: JPEG markers without a length field (ITU T.81 B.1.1.3): TEM, RST0-7, SOI, EOI.
JPEG_STANDALONE_MARKERS = frozenset({0x01, *range(0xD0, 0xDA)})


@dataclass(frozen=True)
class ImageHeader:
    """What a file's header says: size, channels and (for PNG) the colour type."""

    height: int
    width: int
    channels: int
    palette: bool = False

    @property
    def hw(self) -> tuple[int, int]:
        return (self.height, self.width)


def _png_header(f) -> ImageHeader:
    chunk = f.read(25)
    if len(chunk) < 25 or chunk[4:8] != b"IHDR":
        raise ValueError("PNG without an IHDR chunk")
    width, height, _depth, color_type = struct.unpack(">IIBB", chunk[8:18])
    channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(color_type)
    if channels is None or width == 0 or height == 0:
        raise ValueError(f"PNG header is invalid (colour type {color_type}, {width}x{height})")
    return ImageHeader(height, width, channels, palette=color_type == PNG_PALETTE)


def _jpeg_header(f) -> ImageHeader:
    while True:
        byte = f.read(1)
        if not byte:
            raise ValueError("JPEG ends before its frame header")
        if byte != b"\xff":
            continue
        marker = f.read(1)
        while marker == b"\xff":
            marker = f.read(1)
        if not marker:
            raise ValueError("JPEG ends before its frame header")
        code = marker[0]
        if code in JPEG_STANDALONE_MARKERS or code == 0x00:
            continue
        length_bytes = f.read(2)
        if len(length_bytes) < 2:
            raise ValueError("JPEG segment is truncated")
        (length,) = struct.unpack(">H", length_bytes)
        if code in JPEG_SOF_MARKERS:
            segment = f.read(6)
            if len(segment) < 6:
                raise ValueError("JPEG frame header is truncated")
            _precision, height, width, channels = struct.unpack(">BHHB", segment)
            if width == 0 or height == 0:
                raise ValueError(f"JPEG frame header is invalid ({width}x{height})")
            return ImageHeader(height, width, channels)
        f.seek(length - 2, 1)


def read_image_header(path: Path) -> ImageHeader:
    """The header of a PNG or JPEG file; ValueError if it is neither or is damaged."""
    with open(path, "rb") as f:
        start = f.read(8)
        if start == PNG_SIGNATURE:
            return _png_header(f)
        if start[:2] == b"\xff\xd8":
            f.seek(2)
            return _jpeg_header(f)
    raise ValueError("not a PNG or JPEG file")


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return (
        struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    )


def write_label_png(path: Path, labels: np.ndarray, colors: np.ndarray) -> None:
    """Write labels `(H, W)` uint8 as an indexed PNG whose palette is `colors` `(256, 3)` uint8.

    Pixel values are the class indices (any PNG reader that keeps palette indices, e.g. Pillow
    in mode "P", gives the label map back); viewers show the colours.
    """
    labels = np.ascontiguousarray(labels, dtype=np.uint8)
    if labels.ndim != 2 or colors.shape != (256, 3):
        raise ValueError(f"need labels (H, W) and colors (256, 3), got {labels.shape} and {colors.shape}")
    h, w = labels.shape
    rows = np.hstack([np.zeros((h, 1), np.uint8), labels])  # filter type 0 (None) on every row
    data = b"".join(
        [
            PNG_SIGNATURE,
            _png_chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, PNG_PALETTE, 0, 0, 0)),
            _png_chunk(b"PLTE", colors.astype(np.uint8).tobytes()),
            _png_chunk(b"IDAT", zlib.compress(rows.tobytes(), 6)),
            _png_chunk(b"IEND", b""),
        ]
    )
    Path(path).write_bytes(data)
