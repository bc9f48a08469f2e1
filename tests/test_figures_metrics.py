"""The headline mIoU pinned to a confusion matrix worked out by hand: absent classes, ignored
pixels, several frames (torchmetrics' reference in test_figures_metrics_reference.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from skyseg_edge import metrics

#: The ignore label of the data sets (written out: the tests must not follow the module's constant).
IGNORE = 255

#: Three frames over 4 classes; class 3 occurs nowhere (its one prediction is on an ignored
#: pixel), class 0 does. Pairs (truth, prediction) that count, frame by frame:
#: 1: (0,0) (0,1) (1,1) (1,1) (2,2)   2: (2,2) (2,0) (0,0)   3: (1,2) (1,1)
FRAMES = [
    (np.array([[0, 1, 1], [1, 0, 2]]), np.array([[0, 0, 1], [1, IGNORE, 2]])),
    (np.array([[2, 0], [0, 3]]), np.array([[2, 2], [0, IGNORE]])),
    (np.array([[2, 1]]), np.array([[1, 1]])),
]
#: Rows: truth, columns: prediction.
CONFUSION = np.array([
    [2, 1, 0, 0],
    [0, 3, 1, 0],
    [1, 0, 2, 0],
    [0, 0, 0, 0],
])
#: IoU = TP / (row + column - TP): 2/(3+3-2), 3/(4+4-3), 2/(3+3-2), none.
IOU = [0.5, 0.6, 0.5, math.nan]
MIOU = (0.5 + 0.6 + 0.5) / 3


def test_confusion_matrix_counts_truth_by_prediction_without_ignored_pixels():
    assert metrics.IGNORE_INDEX == IGNORE
    assert metrics.confusion_matrix(*FRAMES[0], num_classes=4).tolist() == [
        [1, 1, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0]]
    total = sum(metrics.confusion_matrix(p, t, 4) for p, t in FRAMES)
    assert total.tolist() == CONFUSION.tolist()
    assert metrics.confusion_matrix(*FRAMES[0], num_classes=4).dtype == np.int64


def test_iou_per_class_and_miou_of_the_hand_computed_matrix():
    ious = metrics.iou_per_class(CONFUSION)
    np.testing.assert_allclose(ious, IOU, equal_nan=True)
    assert metrics.mean_iou(CONFUSION) == pytest.approx(MIOU)
    # The plausible wrong rules all give other numbers: absent class as 0, class 0 skipped,
    # the last frame only.
    assert MIOU != pytest.approx(1.6 / 4) and MIOU != pytest.approx(0.55)
    assert metrics.mean_iou(metrics.confusion_matrix(*FRAMES[2], num_classes=4)) == pytest.approx(0.25)


def test_accumulator_sums_every_frame():
    accumulator = metrics.ConfusionAccumulator(4)
    for prediction, truth in FRAMES:
        accumulator.add(prediction, truth)
    assert accumulator.matrix.tolist() == CONFUSION.tolist()
    assert accumulator.miou() == pytest.approx(MIOU)
    np.testing.assert_allclose(accumulator.per_class(), IOU, equal_nan=True)


def test_a_class_only_predicted_counts_with_iou_zero():
    prediction, truth = np.array([[0, 1, 1, 0]]), np.array([[0, 0, 0, 0]])
    np.testing.assert_allclose(metrics.iou_per_class(metrics.confusion_matrix(prediction, truth, 3)),
                               [0.5, 0.0, math.nan], equal_nan=True)
    assert metrics.mean_iou(metrics.confusion_matrix(prediction, truth, 3)) == pytest.approx(0.25)


def test_miou_of_nothing_is_nan():
    assert math.isnan(metrics.mean_iou(np.zeros((3, 3), dtype=np.int64)))
    only_ignored = metrics.confusion_matrix(np.array([[1, 2]]), np.array([[IGNORE, IGNORE]]), 3)
    assert only_ignored.sum() == 0 and math.isnan(metrics.mean_iou(only_ignored))


@pytest.mark.parametrize("prediction, truth, complaint", [
    (np.array([[0, 3]]), np.array([[0, 1]]), "prediction holds class 3, outside 0..2"),
    (np.array([[0, -1]]), np.array([[0, 1]]), "prediction holds class 0, outside 0..2"),
    (np.array([[0, 1]]), np.array([[0, 3]]), "ground truth holds class 3, outside 0..2"),
    (np.array([[0, 1]]), np.array([[-1, 1]]), "ground truth holds class 1, outside 0..2"),
])
def test_classes_outside_the_range_are_refused(prediction, truth, complaint):
    with pytest.raises(ValueError) as error:
        metrics.confusion_matrix(prediction, truth, 3)
    assert str(error.value) == complaint


def test_shapes_must_agree_and_the_largest_class_is_valid():
    with pytest.raises(ValueError) as error:
        metrics.confusion_matrix(np.zeros((2, 3), int), np.zeros((3, 2), int), 3)
    assert str(error.value) == "prediction (2, 3) and ground truth (3, 2) differ in shape"
    top = metrics.confusion_matrix(np.array([[2]]), np.array([[2]]), 3)
    assert top[2, 2] == 1 and top.sum() == 1
    empty = metrics.confusion_matrix(np.array([[5]]), np.array([[IGNORE]]), 3)
    assert empty.shape == (3, 3) and empty.sum() == 0
