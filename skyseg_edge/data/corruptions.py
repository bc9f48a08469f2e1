"""Weather corruptions snow, fog and frost at ImageNet-C's severities 1-5, for any image size.

These follow the ImageNet-C definitions (Hendrycks & Dietterich, "Benchmarking Neural Network
Robustness to Common Corruptions and Perturbations", ICLR 2019) as packaged for arbitrary image
sizes by `imagecorruptions` 1.1.2 (`imagecorruptions/corruptions.py`), with the same parameters,
re-written with numpy and OpenCV. All randomness comes from the `numpy.random.Generator` passed in:
no global random state is read or changed. The random streams differ from the reference, so
outputs match it in distribution, not pixel for pixel (see docs/data.md for the comparison).

Like the reference, the result is truncated (not rounded) to uint8.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import cv2
import numpy as np

from skyseg_edge.data.frost_textures import procedural_frost_textures

CORRUPTIONS = ("snow", "fog", "frost")
#: No shift at all, and every weather a mission can fly in.
CLEAN = "clean"
WEATHERS = (CLEAN, *CORRUPTIONS)
SEVERITIES = (1, 2, 3, 4, 5)


class SnowParams(NamedTuple):
    """ImageNet-C snow: flake layer N(mean, std) zoomed by `zoom`, kept above `threshold`,
    motion-blurred (kernel radius, Gaussian sigma); the image keeps `image_weight` of itself and
    takes the rest from its brightened grey."""

    mean: float
    std: float
    zoom: float
    threshold: float
    blur_radius: int
    blur_sigma: float
    image_weight: float


class FogParams(NamedTuple):
    """ImageNet-C fog: plasma fractal added with weight `strength`, roughness `wibble_decay`."""

    strength: float
    wibble_decay: float


class FrostParams(NamedTuple):
    """ImageNet-C frost: `image_weight * image + frost_weight * frost texture`."""

    image_weight: float
    frost_weight: float


#: Severity 1..5 parameters, `imagecorruptions` 1.1.2 `snow`, `fog`, `frost` (= ImageNet-C).
SNOW = (
    SnowParams(0.1, 0.3, 3.0, 0.5, 10, 4.0, 0.8),
    SnowParams(0.2, 0.3, 2.0, 0.5, 12, 4.0, 0.7),
    SnowParams(0.55, 0.3, 4.0, 0.9, 12, 8.0, 0.7),
    SnowParams(0.55, 0.3, 4.5, 0.85, 12, 8.0, 0.65),
    SnowParams(0.55, 0.3, 2.5, 0.85, 12, 12.0, 0.55),
)
FOG = (
    FogParams(1.5, 2.0),
    FogParams(2.0, 2.0),
    FogParams(2.5, 1.7),
    FogParams(2.5, 1.5),
    FogParams(3.0, 1.4),
)
FROST = (
    FrostParams(1.0, 0.4),
    FrostParams(0.8, 0.6),
    FrostParams(0.7, 0.7),
    FrostParams(0.65, 0.7),
    FrostParams(0.6, 0.75),
)
#: Snow flakes fall at an angle drawn uniformly from this range (degrees), as in the reference.
SNOW_ANGLE_DEG = (-135.0, -45.0)
#: The plasma fractal's initial random amplitude (reference `plasma_fractal`, `wibble = 100`).
PLASMA_WIBBLE = 100.0
#: Frost textures are scaled to cover the image with this margin, as in the reference.
FROST_COVER_MARGIN = 1.1


def _check(image: np.ndarray, severity: int) -> None:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise ValueError(f"image must be a uint8 (H, W, 3) array, got {got}")
    if isinstance(severity, bool) or severity not in SEVERITIES:
        raise ValueError(f"severity must be one of {SEVERITIES}, got {severity!r}")


def _to_uint8(x: np.ndarray) -> np.ndarray:
    """Float image in 0..255 -> uint8, truncating like the reference's `np.uint8(...)`."""
    return np.clip(x, 0, 255).astype(np.uint8)


# Snow -----------------------------------------------------------------------------------------


def _corner_aligned(n_in: int, n_out: int, n_keep: int) -> np.ndarray:
    """Input coordinates of the first `n_keep` of `n_out` samples spanning `n_in` corner to corner."""
    if n_out < 2:
        return np.zeros(n_keep, np.float32)
    return (np.arange(n_keep) * ((n_in - 1) / (n_out - 1))).astype(np.float32)


def clipped_zoom(layer: np.ndarray, zoom: float) -> np.ndarray:
    """The centre `1/zoom` of `layer` `(H, W)` enlarged linearly back to `(H, W)`.

    As the reference (`scipy.ndimage.zoom`, order 1): the enlarged size is `round(size * zoom)`
    and the first and last samples sit on the first and last input samples. This matters: where a
    sample falls between input samples sets the variance of the interpolated noise, and so how
    much of it passes the snow threshold (half-pixel-centred resizing instead changes the mean
    absolute change by +5% at severity 1 and -4% at severity 2, and SSIM by -0.05 and +0.04).
    """
    h, w = layer.shape
    ch, cw = int(math.ceil(h / zoom)), int(math.ceil(w / zoom))
    top, left = (h - ch) // 2, (w - cw) // 2
    centre = np.ascontiguousarray(layer[top : top + ch, left : left + cw])
    ys = _corner_aligned(ch, max(h, round(ch * zoom)), h)
    xs = _corner_aligned(cw, max(w, round(cw * zoom)), w)
    map_x = np.broadcast_to(xs[None, :], (h, w))
    map_y = np.broadcast_to(ys[:, None], (h, w))
    return cv2.remap(
        centre,
        np.ascontiguousarray(map_x),
        np.ascontiguousarray(map_y),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )


def motion_blur_kernel(
    radius: int, sigma: float, angle_deg: float, hw: tuple[int, int]
) -> tuple[np.ndarray, tuple[int, int]]:
    """The reference's motion blur as a correlation kernel and its anchor `(x, y)`.

    The reference sums `width = 2 * radius + 1` copies of the image, copy i shifted by
    `(dx_i, dy_i) = -ceil(i * (cos, sin)(angle) - 0.5)` and weighted by a one-sided Gaussian
    `exp(-i^2 / (2 sigma^2))` normalised over the width; copies shifted past the image are
    dropped. Output pixel p is then `sum_i k_i * image[p - (dx_i, dy_i)]`.
    """
    width = 2 * radius + 1
    i = np.arange(width)
    weights = np.exp(-(i**2) / (2 * sigma**2))
    weights /= weights.sum()
    a = math.radians(angle_deg)
    dy = -np.ceil(i * math.sin(a) - 0.5).astype(int)
    dx = -np.ceil(i * math.cos(a) - 0.5).astype(int)
    stop = np.flatnonzero((np.abs(dy) >= hw[0]) | (np.abs(dx) >= hw[1]))
    n = int(stop[0]) if stop.size else width
    dx, dy, weights = dx[:n], dy[:n], weights[:n]
    # Kernel cell (ky, kx) multiplies image[p + (kx, ky) - anchor]; we need image[p - (dx, dy)].
    ox, oy = -dx, -dy
    x0, y0 = ox.min(), oy.min()
    kernel = np.zeros((oy.max() - y0 + 1, ox.max() - x0 + 1), np.float32)
    np.add.at(kernel, (oy - y0, ox - x0), weights.astype(np.float32))
    return kernel, (int(-x0), int(-y0))


def snow(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """ImageNet-C snow: blurred falling flakes over a brightened image."""
    _check(image, severity)
    p = SNOW[severity - 1]
    h, w = image.shape[:2]
    x = image.astype(np.float32) / 255.0
    layer = rng.normal(p.mean, p.std, (h, w)).astype(np.float32)
    layer = clipped_zoom(layer, p.zoom)
    layer[layer < p.threshold] = 0
    np.clip(layer, 0, 1, out=layer)
    kernel, anchor = motion_blur_kernel(p.blur_radius, p.blur_sigma, rng.uniform(*SNOW_ANGLE_DEG), (h, w))
    layer = cv2.filter2D(layer, -1, kernel, anchor=anchor, borderType=cv2.BORDER_REPLICATE)
    layer = np.round(layer * 255) / 255  # the reference quantises the flakes to 8 bits
    grey = cv2.cvtColor(x, cv2.COLOR_RGB2GRAY)[..., None]
    x = p.image_weight * x + (1 - p.image_weight) * np.maximum(x, grey * 1.5 + 0.5)
    flakes = (layer + layer[::-1, ::-1])[..., None]
    return _to_uint8(np.clip(x + flakes, 0, 1) * 255)


# Fog ------------------------------------------------------------------------------------------


def plasma_fractal(rng: np.random.Generator, mapsize: int, wibble_decay: float) -> np.ndarray:
    """Diamond-square height map `(mapsize, mapsize)` float64 in 0..1 (tiles seamlessly).

    The reference's recurrence: every new point is the mean of its 4 neighbours plus
    `wibble * U(-wibble, wibble)`, with `wibble` divided by `wibble_decay` at every level.
    """
    if mapsize < 2 or mapsize & (mapsize - 1):
        raise ValueError(f"mapsize must be a power of two >= 2, got {mapsize}")
    m = np.zeros((mapsize, mapsize), np.float64)
    step, wibble = mapsize, PLASMA_WIBBLE

    def wibbled_mean(total: np.ndarray) -> np.ndarray:
        return total / 4 + wibble * rng.uniform(-wibble, wibble, total.shape)

    while step >= 2:
        half = step // 2
        corners = m[0::step, 0::step]
        square = corners + np.roll(corners, -1, axis=0)
        square += np.roll(square, -1, axis=1)
        m[half::step, half::step] = wibbled_mean(square)
        centres = m[half::step, half::step]
        corners = m[0::step, 0::step]
        left = centres + np.roll(centres, 1, axis=0) + corners + np.roll(corners, -1, axis=1)
        m[0::step, half::step] = wibbled_mean(left)
        top = centres + np.roll(centres, 1, axis=1) + corners + np.roll(corners, -1, axis=0)
        m[half::step, 0::step] = wibbled_mean(top)
        step = half
        wibble /= wibble_decay
    m -= m.min()
    return m / m.max()


def fog(image: np.ndarray, severity: int, rng: np.random.Generator) -> np.ndarray:
    """ImageNet-C fog: a plasma fractal added to the image, renormalised to its brightest value."""
    _check(image, severity)
    p = FOG[severity - 1]
    h, w = image.shape[:2]
    mapsize = 1 << (max(h, w, 2) - 1).bit_length()  # the reference's next_power_of_2(max side)
    x = image.astype(np.float32) / 255.0
    max_value = float(x.max())
    haze = plasma_fractal(rng, mapsize, p.wibble_decay)[:h, :w, None].astype(np.float32)
    x += p.strength * haze
    return _to_uint8(np.clip(x * (max_value / (max_value + p.strength)), 0, 1) * 255)


# Frost ----------------------------------------------------------------------------------------


def _frost_crop(texture: np.ndarray, hw: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A random `hw` crop of `texture` scaled (bicubic) to cover `hw` with a 10% margin."""
    th, tw = texture.shape[:2]
    scale = max(1.0, hw[0] / th, hw[1] / tw) * FROST_COVER_MARGIN
    size = (int(math.ceil(tw * scale)), int(math.ceil(th * scale)))
    scaled = cv2.resize(texture, size, interpolation=cv2.INTER_CUBIC)
    y = int(rng.integers(0, max(scaled.shape[0] - hw[0], 1)))
    x = int(rng.integers(0, max(scaled.shape[1] - hw[1], 1)))
    return scaled[y : y + hw[0], x : x + hw[1]]


def frost(
    image: np.ndarray, severity: int, rng: np.random.Generator, textures: Sequence[np.ndarray] | None = None
) -> np.ndarray:
    """ImageNet-C frost: the image blended with a random crop of a frost texture.

    `textures` are uint8 RGB `(h, w, 3)` frost images, one picked at random; by default the
    procedural ones (`procedural_frost_textures`), or pass `reference_frost_textures()`.
    """
    _check(image, severity)
    p = FROST[severity - 1]
    textures = procedural_frost_textures() if textures is None else textures
    texture = textures[int(rng.integers(len(textures)))]
    crop = _frost_crop(texture, image.shape[:2], rng).astype(np.float32)
    return _to_uint8(p.image_weight * image.astype(np.float32) + p.frost_weight * crop)


_BY_NAME = {"snow": snow, "fog": fog, "frost": frost}


def corrupt(image: np.ndarray, name: str, severity: int, rng: np.random.Generator) -> np.ndarray:
    """`image` uint8 `(H, W, 3)` RGB with corruption `name` at `severity` (1..5): same shape, uint8."""
    if name not in _BY_NAME:
        raise ValueError(f"unknown corruption {name!r}; valid: {', '.join(CORRUPTIONS)}")
    return _BY_NAME[name](image, severity, rng)
