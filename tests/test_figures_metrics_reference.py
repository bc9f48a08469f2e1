"""The mIoU against a well-kept reference: torchmetrics' multiclass Jaccard index (macro average,
ignore_index 255), on random frames with absent classes and ignored pixels."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchmetrics.classification import MulticlassJaccardIndex

from skyseg_edge import metrics

IGNORE = 255


def test_agrees_with_torchmetrics_on_random_frames_with_absent_classes_and_ignored_pixels():
    rng = np.random.default_rng(7)
    classes = 6
    accumulator = metrics.ConfusionAccumulator(classes)
    reference = MulticlassJaccardIndex(num_classes=classes, average="macro", ignore_index=IGNORE)
    reference_per_class = MulticlassJaccardIndex(num_classes=classes, average="none", ignore_index=IGNORE)
    for _ in range(4):
        # Classes 4 and 5 never occur; about a tenth of the pixels are ignored.
        truth = rng.integers(0, 4, size=(17, 23))
        truth[rng.random(truth.shape) < 0.1] = IGNORE
        prediction = np.where(rng.random(truth.shape) < 0.6, truth, rng.integers(0, 4, size=truth.shape))
        prediction[truth == IGNORE] = rng.integers(0, classes, size=int((truth == IGNORE).sum()))
        accumulator.add(prediction, truth)
        reference.update(torch.from_numpy(prediction), torch.from_numpy(truth))
        reference_per_class.update(torch.from_numpy(prediction), torch.from_numpy(truth))
    assert accumulator.miou() == pytest.approx(float(reference.compute()), abs=1e-6)
    ious = accumulator.per_class()
    assert np.isnan(ious[4:]).all()
    np.testing.assert_allclose(ious[:4], reference_per_class.compute().numpy()[:4], atol=1e-6)
