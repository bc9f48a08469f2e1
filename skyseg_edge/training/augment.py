"""Augmentations suited to nadir aerial views.

A camera looking straight down has no canonical orientation, so every rotation by 90 degrees and
every flip is a valid view; flight altitude varies a little, so the scale jitters mildly (a wide
range would blur the link between ground sample distance and object size that the leader and
follower cameras rely on); light and cheap sensors vary, so colour, blur and noise jitter too.
Weather corruptions are never used in training: they are the test-time shift.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from skyseg_edge.data.classes import IGNORE_INDEX


@dataclass(frozen=True)
class AugmentConfig:
    crop_hw: tuple[int, int] = (256, 256)
    scale_range: tuple[float, float] = (0.8, 1.25)
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue_deg: float = 6.0
    blur_probability: float = 0.2
    noise_probability: float = 0.2
    max_noise_sigma: float = 6.0


def _random_crop(image: np.ndarray, labels: np.ndarray, crop_hw: tuple[int, int],
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A crop of crop_hw; views smaller than the crop are padded (labels with IGNORE_INDEX)."""
    crop_h, crop_w = crop_hw
    height, width = labels.shape
    pad_h, pad_w = max(crop_h - height, 0), max(crop_w - width, 0)
    if pad_h or pad_w:
        image = cv2.copyMakeBorder(image, 0, pad_h, 0, pad_w, cv2.BORDER_CONSTANT, value=0)
        labels = cv2.copyMakeBorder(labels, 0, pad_h, 0, pad_w, cv2.BORDER_CONSTANT, value=IGNORE_INDEX)
        height, width = labels.shape
    y = int(rng.integers(0, height - crop_h + 1))
    x = int(rng.integers(0, width - crop_w + 1))
    return image[y:y + crop_h, x:x + crop_w], labels[y:y + crop_h, x:x + crop_w]


def _jitter_colour(image: np.ndarray, config: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV_FULL).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-config.hue_deg, config.hue_deg) * 256.0 / 360.0) % 256.0
    hsv[..., 1] *= 1.0 + rng.uniform(-config.saturation, config.saturation)
    image = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB_FULL).astype(np.float32)
    mean = image.mean()
    image = (image - mean) * (1.0 + rng.uniform(-config.contrast, config.contrast)) + mean
    image *= 1.0 + rng.uniform(-config.brightness, config.brightness)
    return image


def augment(image: np.ndarray, labels: np.ndarray, config: AugmentConfig,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One augmented training sample: image (h, w, 3) uint8 and labels (h, w) uint8 at crop_hw."""
    scale = rng.uniform(*config.scale_range)
    if abs(scale - 1.0) > 1e-3:
        size_wh = (max(1, round(labels.shape[1] * scale)), max(1, round(labels.shape[0] * scale)))
        image = cv2.resize(np.ascontiguousarray(image), size_wh, interpolation=cv2.INTER_LINEAR)
        labels = cv2.resize(np.ascontiguousarray(labels), size_wh, interpolation=cv2.INTER_NEAREST)
    image, labels = _random_crop(np.asarray(image), np.asarray(labels), config.crop_hw, rng)
    turns = int(rng.integers(0, 4))
    if config.crop_hw[0] != config.crop_hw[1]:
        turns = 2 * (turns % 2)
    image, labels = np.rot90(image, turns), np.rot90(labels, turns)
    if rng.random() < 0.5:
        image, labels = image[:, ::-1], labels[:, ::-1]
    image = _jitter_colour(np.ascontiguousarray(image), config, rng)
    if rng.random() < config.blur_probability:
        image = cv2.GaussianBlur(image, (0, 0), sigmaX=rng.uniform(0.3, 1.2))
    if rng.random() < config.noise_probability:
        image = image + rng.normal(0.0, rng.uniform(1.0, config.max_noise_sigma), image.shape).astype(np.float32)
    return np.clip(image, 0, 255).astype(np.uint8), np.ascontiguousarray(labels)
