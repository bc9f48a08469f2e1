"""Smooth random fields for textures and terrain, drawn from an explicit `numpy.random.Generator`.

Value noise: i.i.d. normal values on a coarse grid, interpolated bicubically. Octaves are summed at a
reduced resolution and upsampled once, so a full-resolution field costs one resize.
"""

from __future__ import annotations

import cv2
import numpy as np


def _resize(field: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    return cv2.resize(field, (hw[1], hw[0]), interpolation=cv2.INTER_CUBIC)


def _standardise(field: np.ndarray) -> np.ndarray:
    """Zero mean, unit standard deviation (estimated on a subsample, which is plenty)."""
    sample = field[::4, ::4]
    return (field - sample.mean()) / max(float(sample.std()), 1e-6)


def value_noise(rng: np.random.Generator, hw: tuple[int, int], cell_px: float) -> np.ndarray:
    """A smooth field `(H, W)` float32, zero mean, unit std, with features about `cell_px` wide."""
    grid_hw = (max(2, round(hw[0] / cell_px) + 2), max(2, round(hw[1] / cell_px) + 2))
    grid = rng.standard_normal(grid_hw, dtype=np.float32)
    return _standardise(_resize(grid, hw))


def fractal_noise(
    rng: np.random.Generator,
    hw: tuple[int, int],
    cells_px: tuple[float, ...],
    gains: tuple[float, ...],
    work_scale: int = 4,
) -> np.ndarray:
    """Sum of value-noise octaves `(H, W)` float32, zero mean, unit std.

    The octaves are summed at `1/work_scale` of the resolution (so the finest cell should be at
    least `2 * work_scale` pixels) and upsampled once.
    """
    work_hw = (max(2, hw[0] // work_scale), max(2, hw[1] // work_scale))
    total = np.zeros(work_hw, dtype=np.float32)
    for cell_px, gain in zip(cells_px, gains, strict=True):
        total += gain * value_noise(rng, work_hw, cell_px / work_scale)
    return _standardise(_resize(total, hw))
