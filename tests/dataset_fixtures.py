"""Tiny data sets written in the real data sets' layouts (imported by the tests, not collected).

- `write_sdd_kaggle`: Kaggle's Semantic Drone Dataset, `semantic_drone_dataset/original_images/*.jpg`
  and `label_images_semantic/*.png` (class indices);
- `write_sdd_original`: the original release, `training_set/images/*.jpg`, RGB label maps in
  `training_set/gt/semantic/label_images/*.png` and `training_set/gt/semantic/class_dict.csv`
  (name, r, g, b), with a `conflicting` row;
- `write_floodnet`: FloodNet, `<split>/<split>-org-img/*.jpg` and `<split>/<split>-label-img/*_lab.png`.

Labels are blocks of classes (so a model sees shapes, not noise) drawn from a seed; the image
is each class's colour plus noise, so the two agree.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from skyseg_edge.data import SDD_CLASSES, palette

#: The original release's colour of pixels the annotators did not agree on.
CONFLICTING_RGB = (255, 0, 0)


def block_labels(seed: int, num_classes: int, hw: tuple[int, int], block: int = 10) -> np.ndarray:
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, num_classes, (-(-hw[0] // block), -(-hw[1] // block)), dtype=np.uint8)
    return np.kron(coarse, np.ones((block, block), np.uint8))[: hw[0], : hw[1]]


def image_of(labels: np.ndarray, num_classes: int, seed: int) -> np.ndarray:
    """RGB uint8: the class colours of `labels` with some noise."""
    colours = palette(num_classes).astype(np.int16)
    noise = np.random.default_rng(seed).integers(-12, 13, (*labels.shape, 3))
    return np.clip(colours[np.minimum(labels, num_classes - 1)] + noise, 0, 255).astype(np.uint8)


def write_rgb(path: Path, rgb: np.ndarray, quality: int = 95) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if path.suffix == ".jpg" else []
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)


def write_indices(path: Path, labels: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), labels)


def write_sdd_kaggle(root: Path, count: int = 5, hw: tuple[int, int] = (80, 120)) -> Path:
    folder = root / "semantic_drone_dataset"
    for i in range(count):
        labels = block_labels(i, len(SDD_CLASSES), hw)
        write_rgb(folder / "original_images" / f"{i:03d}.jpg", image_of(labels, len(SDD_CLASSES), i))
        write_indices(folder / "label_images_semantic" / f"{i:03d}.png", labels)
    return root


def write_class_table(path: Path, names=SDD_CLASSES, conflicting: bool = True) -> None:
    colours = palette(len(names))
    rows = ["name, r, g, b"] + [f"{name}, {r}, {g}, {b}" for name, (r, g, b) in zip(names, colours.tolist())]
    if conflicting:
        rows.append("conflicting, {}, {}, {}".format(*CONFLICTING_RGB))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")


def original_rgb_labels(labels: np.ndarray, num_classes: int) -> np.ndarray:
    """Class indices -> the original release's RGB label map; 255 -> the conflicting colour."""
    lut = np.zeros((256, 3), np.uint8)
    lut[:num_classes] = palette(num_classes)
    lut[255] = CONFLICTING_RGB
    return lut[labels]


def write_sdd_original(root: Path, count: int = 5, hw: tuple[int, int] = (80, 120)) -> Path:
    """Scene i's labels are `block_labels(i, 23, hw)` with the top-left 5x5 pixels conflicting."""
    folder = root / "semantic_drone_dataset" / "training_set"
    write_class_table(folder / "gt" / "semantic" / "class_dict.csv")
    for i in range(count):
        labels = block_labels(i, len(SDD_CLASSES), hw)
        image = image_of(labels, len(SDD_CLASSES), i)
        labels[:5, :5] = 255
        write_rgb(folder / "images" / f"{i:03d}.jpg", image)
        write_rgb(folder / "gt" / "semantic" / "label_images" / f"{i:03d}.png",
                  original_rgb_labels(labels, len(SDD_CLASSES)))
    return root


def write_floodnet(root: Path, counts=(("train", 3), ("val", 2), ("test", 2)), hw=(90, 120)) -> Path:
    for split, count in counts:
        for i in range(count):
            labels = block_labels(100 * len(split) + i, 10, hw)
            write_rgb(root / split / f"{split}-org-img" / f"{split}{i}.jpg", image_of(labels, 10, i))
            write_indices(root / split / f"{split}-label-img" / f"{split}{i}_lab.png", labels)
    return root
