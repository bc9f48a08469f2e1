"""Frost textures for the frost corruption: procedural ones by default, or the reference's files.

ImageNet-C's frost blends the image with a crop of one of five photographs of frost on glass
(`imagecorruptions` 1.1.2 draws from `frost1.png` ... `frost5.jpg`; it ships a sixth it never
picks). This project does not depend on those files: it draws five textures of ice crystals
procedurally, each with the size and the per-channel mean and standard deviation of one reference
photograph, so that the blend changes an image by the same amount on average. The reference files
can still be read, without importing that package, by `reference_frost_textures()`.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from skyseg_edge.data.noise import fractal_noise, value_noise


class FrostStyle(NamedTuple):
    """One procedural frost texture: size `(h, w)`, RGB mean and std, and the weights of its
    pattern's parts (cloudy glass, ripples, crystals of a typical length)."""

    hw: tuple[int, int]
    mean_rgb: tuple[float, float, float]
    std_rgb: tuple[float, float, float]
    clouds: float
    ripples: float
    crystals: int
    crystal_len_px: float


#: Sizes, RGB means and RGB standard deviations measured on imagecorruptions 1.1.2's
#: frost1.png ... frost5.jpg (frost2 and frost3 are the same photograph), with a pattern chosen
#: to look like each: glassy ripples (1), dense small crystals (2, 3), grey crystals (4), large
#: ferns over dark glass (5).
FROST_STYLES = (
    FrostStyle((600, 900), (77.7, 149.1, 165.7), (26.9, 16.5, 15.3), 0.5, 0.5, 1500, 20.0),
    FrostStyle((315, 560), (200.8, 205.4, 214.5), (21.4, 22.1, 22.6), 0.9, 0.0, 1800, 32.0),
    FrostStyle((315, 560), (200.8, 205.4, 214.5), (21.4, 22.1, 22.6), 0.9, 0.0, 1800, 32.0),
    FrostStyle((350, 527), (137.6, 152.8, 165.2), (28.5, 28.5, 29.9), 0.3, 0.3, 1600, 18.0),
    FrostStyle((495, 660), (112.4, 123.4, 134.8), (44.4, 43.3, 41.7), 1.0, 0.0, 700, 60.0),
)
#: Seed of the procedural textures (fixed: they are assets, the same in every process).
FROST_TEXTURE_SEED = 2019
#: Brightness levels of the crystals (each crystal gets one).
DENDRITE_LEVELS = (0.4, 0.6, 0.8, 1.0)
#: Files of the reference that its frost corruption picks from.
REFERENCE_FROST_FILES = ("frost1.png", "frost2.png", "frost3.png", "frost4.jpg", "frost5.jpg")


def _dendrites(rng: np.random.Generator, hw: tuple[int, int], count: int, length_px: float) -> np.ndarray:
    """Ice crystals `(h, w)` float32: `count` stems with side branches at +-60 degrees."""
    h, w = hw
    starts = rng.uniform(0, 1, (count, 1, 2)) * (w, h)
    angles = rng.uniform(0, 2 * np.pi, (count, 1))
    lengths = rng.lognormal(np.log(length_px), 0.5, (count, 1))
    brightness = rng.integers(0, len(DENDRITE_LEVELS), count)
    stem = np.stack([np.cos(angles), np.sin(angles)], -1)
    t = np.arange(0.15, 0.95, 0.12)[None, :]
    bases = starts + (t * lengths)[..., None] * stem
    branch_len = ((1 - t) * lengths * 0.45)[..., None]
    segments = [np.stack([starts[:, 0], (starts + lengths[..., None] * stem)[:, 0]], 1)]
    for side in (-1.0, 1.0):
        a = angles + side * np.pi / 3
        tips = bases + branch_len * np.stack([np.cos(a), np.sin(a)], -1)
        segments.append(np.stack([bases, tips], 2).reshape(-1, 2, 2))
    owner = np.concatenate(
        [np.arange(count), np.repeat(np.arange(count), t.size), np.repeat(np.arange(count), t.size)]
    )
    lines = np.round(np.concatenate(segments) * 16).astype(np.int32)
    layer = np.zeros(hw, np.float32)
    for level, value in enumerate(DENDRITE_LEVELS):
        cv2.polylines(layer, list(lines[brightness[owner] == level]), False, value, 1, cv2.LINE_AA, 4)
    return 0.6 * layer + 0.8 * cv2.GaussianBlur(layer, (0, 0), 1.5)


def _ripples(rng: np.random.Generator, hw: tuple[int, int]) -> np.ndarray:
    """Glassy ripple lines `(h, w)`: ridges of value noise at a few scales."""
    total = np.zeros(hw, np.float32)
    for cell_px, gain in ((180.0, 1.0), (80.0, 0.6), (35.0, 0.3)):
        total += gain * (1.0 - np.abs(value_noise(rng, hw, cell_px)))
    return total


def draw_frost_texture(rng: np.random.Generator, style: FrostStyle) -> np.ndarray:
    """One frost texture `style.hw + (3,)` uint8 RGB with `style`'s mean and std per channel."""
    hw = style.hw
    pattern = style.clouds * fractal_noise(rng, hw, (hw[1] / 2, hw[1] / 6), (1.0, 0.5), work_scale=2)
    pattern += style.ripples * _ripples(rng, hw)
    if style.crystals:
        pattern += 3.0 * _dendrites(rng, hw, style.crystals, style.crystal_len_px)
    pattern = (pattern - pattern.mean()) / pattern.std()
    rgb = np.asarray(style.mean_rgb, np.float32) + pattern[..., None] * np.asarray(style.std_rgb, np.float32)
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=1)
def procedural_frost_textures() -> tuple[np.ndarray, ...]:
    """The five procedural frost textures (uint8 RGB, read-only), drawn once per process."""
    rng = np.random.default_rng(FROST_TEXTURE_SEED)
    textures = tuple(draw_frost_texture(rng, style) for style in FROST_STYLES)
    for texture in textures:
        texture.flags.writeable = False
    return textures


def reference_frost_texture_dir() -> Path:
    """Where the installed `imagecorruptions` package keeps its frost images (not imported)."""
    spec = importlib.util.find_spec("imagecorruptions")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the imagecorruptions package is not installed")
    return Path(next(iter(spec.submodule_search_locations))) / "frost"


def reference_frost_textures() -> tuple[np.ndarray, ...]:
    """The reference's five frost photographs as uint8 RGB arrays, in its order."""
    folder = reference_frost_texture_dir()
    textures = []
    for name in REFERENCE_FROST_FILES:
        bgr = cv2.imread(str(folder / name), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FileNotFoundError(f"cannot read frost texture {folder / name}")
        textures.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return tuple(textures)
