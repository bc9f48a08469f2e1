"""Segmentation metrics: confusion matrices, per-class IoU and mIoU.

Pixels whose ground truth is `IGNORE_INDEX` (255) are not counted. A class that appears neither
in the ground truth nor in the prediction of everything accumulated has no IoU (NaN) and is left
out of the mean, as in the usual mIoU of segmentation benchmarks (mmsegmentation's `nanmean`).
"""

from __future__ import annotations

import numpy as np

from skyseg_edge.data.classes import IGNORE_INDEX


def confusion_matrix(prediction: np.ndarray, ground_truth: np.ndarray, num_classes: int) -> np.ndarray:
    """Counts of (true class, predicted class) pairs.

    prediction, ground_truth: integer arrays of the same shape (H, W).
    Returns int64 (num_classes, num_classes), rows = ground truth.
    """
    if prediction.shape != ground_truth.shape:
        raise ValueError(f"prediction {prediction.shape} and ground truth {ground_truth.shape} differ in shape")
    truth = ground_truth.reshape(-1).astype(np.int64)
    pred = prediction.reshape(-1).astype(np.int64)
    valid = truth != IGNORE_INDEX
    truth, pred = truth[valid], pred[valid]
    if truth.size and (truth.max() >= num_classes or truth.min() < 0):
        raise ValueError(f"ground truth holds class {int(truth.max())}, outside 0..{num_classes - 1}")
    if pred.size and (pred.max() >= num_classes or pred.min() < 0):
        raise ValueError(f"prediction holds class {int(pred.max())}, outside 0..{num_classes - 1}")
    counts = np.bincount(truth * num_classes + pred, minlength=num_classes * num_classes)
    return counts.reshape(num_classes, num_classes)


def class_unions(confusion: np.ndarray) -> np.ndarray:
    """Per class, the pixels labelled it or truly it (the union of its IoU), float64."""
    confusion = confusion.astype(np.float64)
    return confusion.sum(axis=0) + confusion.sum(axis=1) - np.diag(confusion)


def iou_per_class(confusion: np.ndarray) -> np.ndarray:
    """IoU of every class from a confusion matrix; NaN where a class never occurs."""
    union = class_unions(confusion)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, np.diag(confusion) / union, np.nan)


def mean_iou(confusion: np.ndarray) -> float:
    """mIoU in [0, 1] over the classes that occur; NaN if none does."""
    ious = iou_per_class(confusion)
    return float(np.nanmean(ious)) if np.isfinite(ious).any() else float("nan")


class ConfusionAccumulator:
    """Sums confusion matrices over a stream of frames."""

    def __init__(self, num_classes: int):
        self.num_classes = num_classes
        self.matrix = np.zeros((num_classes, num_classes), dtype=np.int64)

    def add(self, prediction: np.ndarray, ground_truth: np.ndarray) -> None:
        self.matrix += confusion_matrix(prediction, ground_truth, self.num_classes)

    def miou(self) -> float:
        return mean_iou(self.matrix)

    def per_class(self) -> np.ndarray:
        return iou_per_class(self.matrix)
