"""Class names, the ignore index, and colour palettes for label maps.

Label maps are integer arrays `(H, W)`; `IGNORE_INDEX` (255) marks pixels without ground truth and
is never a class.
"""

from __future__ import annotations

import numpy as np

#: FloodNet's 10 classes in the order of its label files (FloodNet-Supervised v1.0).
FLOODNET_CLASSES: tuple[str, ...] = (
    "background",
    "building-flooded",
    "building-non-flooded",
    "road-flooded",
    "road-non-flooded",
    "water",
    "tree",
    "vehicle",
    "pool",
    "grass",
)

#: The Semantic Drone Dataset's 23 classes in the order of `label_images_semantic` (class 0 is
#: "unlabeled", which the data set counts as a class).
SDD_CLASSES: tuple[str, ...] = (
    "unlabeled",
    "paved-area",
    "dirt",
    "grass",
    "gravel",
    "water",
    "rocks",
    "pool",
    "vegetation",
    "roof",
    "wall",
    "window",
    "door",
    "fence",
    "fence-pole",
    "person",
    "dog",
    "car",
    "bicycle",
    "tree",
    "bald-tree",
    "ar-marker",
    "obstacle",
)

IGNORE_INDEX = 255

#: Colour of ignored pixels in `colorize` (white: no class uses it).
IGNORE_COLOR = (255, 255, 255)

#: FloodNet's visualisation colours (RGB), as used by the FloodNet challenge tooling.
FLOODNET_PALETTE = (
    (0, 0, 0),
    (196, 0, 0),
    (255, 128, 128),
    (128, 128, 0),
    (128, 128, 128),
    (0, 191, 255),
    (34, 139, 34),
    (123, 37, 118),
    (0, 68, 255),
    (127, 224, 104),
)

#: The Semantic Drone Dataset's colours (RGB) from its `class_dict_seg.csv`.
SDD_PALETTE = (
    (0, 0, 0),
    (128, 64, 128),
    (130, 76, 0),
    (0, 102, 0),
    (112, 103, 87),
    (28, 42, 168),
    (48, 41, 30),
    (0, 50, 89),
    (107, 142, 35),
    (70, 70, 70),
    (102, 102, 156),
    (254, 228, 12),
    (254, 148, 12),
    (190, 153, 153),
    (153, 153, 153),
    (255, 22, 96),
    (102, 51, 0),
    (9, 143, 150),
    (119, 11, 32),
    (51, 51, 0),
    (190, 250, 190),
    (112, 150, 146),
    (2, 135, 115),
)


def _bit_interleaved_palette(num_classes: int) -> np.ndarray:
    """The PASCAL VOC colour map: class bits spread over the high bits of R, G and B."""
    colors = np.zeros((num_classes, 3), dtype=np.uint8)
    for index in range(num_classes):
        value, r, g, b = index, 0, 0, 0
        for shift in range(7, -1, -1):
            r |= (value & 1) << shift
            g |= ((value >> 1) & 1) << shift
            b |= ((value >> 2) & 1) << shift
            value >>= 3
        colors[index] = (r, g, b)
    return colors


def palette(num_classes: int) -> np.ndarray:
    """Colours `(num_classes, 3)` uint8 RGB.

    10 classes get FloodNet's colours, 23 the Semantic Drone Dataset's, any other count the
    PASCAL VOC colour map.
    """
    if not 1 <= num_classes <= 255:
        raise ValueError(f"num_classes must be in 1..255, got {num_classes}")
    if num_classes == len(FLOODNET_PALETTE):
        return np.array(FLOODNET_PALETTE, dtype=np.uint8)
    if num_classes == len(SDD_PALETTE):
        return np.array(SDD_PALETTE, dtype=np.uint8)
    return _bit_interleaved_palette(num_classes)


def colorize(labels: np.ndarray, num_classes: int = len(FLOODNET_CLASSES)) -> np.ndarray:
    """Label map `(H, W)` -> colour image `(H, W, 3)` uint8 RGB; ignored pixels are white.

    Raises ValueError for a label that is neither a class below `num_classes` nor `IGNORE_INDEX`.
    """
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ValueError(f"labels must be (H, W), got shape {labels.shape}")
    lut = np.zeros((256, 3), dtype=np.uint8)
    lut[:num_classes] = palette(num_classes)
    lut[IGNORE_INDEX] = IGNORE_COLOR
    valid = (labels >= 0) & ((labels < num_classes) | (labels == IGNORE_INDEX))
    if not valid.all():
        bad = np.unique(labels[~valid])[:8].tolist()
        raise ValueError(f"labels outside 0..{num_classes - 1} and {IGNORE_INDEX}: {bad}")
    return lut[labels.astype(np.uint8)]
