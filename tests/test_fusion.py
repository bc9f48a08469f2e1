import numpy as np
import pytest
import torch

from skyseg_edge.fusion import COARSE_SOURCE, Refinement, fuse_refinements
from skyseg_edge.pipeline import probabilities_and_labels


def coarse(height=8, width=12, label=0, probability=0.6):
    return np.full((height, width), label, np.int16), np.full((height, width), probability, np.float32)


def test_replacement_pastes_every_refined_label_into_its_box():
    labels, probabilities = coarse()
    refined = Refinement(box=(6, 0, 12, 4), labels=np.full((4, 6), 2, np.int16),
                         probabilities=np.full((4, 6), 0.1, np.float32))
    fused = fuse_refinements(labels, probabilities, {1: refined}, "replacement")
    assert (fused.labels[0:4, 6:12] == 2).all()
    assert (fused.labels[4:, :] == 0).all() and (fused.labels[:4, :6] == 0).all()
    assert (fused.source[0:4, 6:12] == 1).all() and (fused.source[4:, :] == COARSE_SOURCE).all()


def test_probability_comparison_keeps_the_more_confident_label_per_pixel():
    labels, probabilities = coarse(probability=0.6)
    refined_probabilities = np.full((4, 6), 0.5, np.float32)
    refined_probabilities[:, :3] = 0.9
    refined = Refinement(box=(0, 4, 6, 8), labels=np.full((4, 6), 5, np.int16), probabilities=refined_probabilities)
    fused = fuse_refinements(labels, probabilities, {2: refined}, "probability")
    assert (fused.labels[4:8, 0:3] == 5).all() and (fused.probabilities[4:8, 0:3] == np.float32(0.9)).all()
    assert (fused.labels[4:8, 3:6] == 0).all() and (fused.probabilities[4:8, 3:6] == np.float32(0.6)).all()


def test_a_missing_box_keeps_the_coarse_result_and_inputs_are_untouched():
    labels, probabilities = coarse(label=3)
    before = labels.copy()
    fused = fuse_refinements(labels, probabilities, {}, "probability")
    assert np.array_equal(fused.labels, before) and (fused.source == COARSE_SOURCE).all()
    refined = Refinement(box=(0, 0, 6, 4), labels=np.ones((4, 6), np.int16), probabilities=np.ones((4, 6), np.float32))
    fuse_refinements(labels, probabilities, {0: refined}, "replacement")
    assert np.array_equal(labels, before)


def test_refinements_at_capture_size_are_resized_to_their_box():
    labels, probabilities = coarse(height=8, width=12)
    refined_labels = np.zeros((8, 12), np.int16)
    refined_labels[:, 6:] = 4
    refined = Refinement(box=(0, 0, 6, 4), labels=refined_labels, probabilities=np.ones((8, 12), np.float32))
    fused = fuse_refinements(labels, probabilities, {0: refined}, "replacement")
    assert (fused.labels[0:4, 0:3] == 0).all() and (fused.labels[0:4, 3:6] == 4).all()


def test_bad_boxes_and_methods_are_errors():
    labels, probabilities = coarse()
    outside = Refinement(box=(10, 0, 14, 4), labels=np.zeros((4, 4), np.int16), probabilities=np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="outside"):
        fuse_refinements(labels, probabilities, {0: outside})
    with pytest.raises(ValueError, match="valid: replacement, probability"):
        fuse_refinements(labels, probabilities, {}, "average")


def test_a_tie_in_probability_keeps_the_coarse_label():
    labels, probabilities = coarse(label=1, probability=0.6)
    refined_probabilities = np.full((4, 6), 0.6, np.float32)
    refined_probabilities[0, 0] = 0.7
    refined = Refinement(box=(0, 0, 6, 4), labels=np.full((4, 6), 4, np.int16), probabilities=refined_probabilities)
    fused = fuse_refinements(labels, probabilities, {0: refined}, "probability")
    assert fused.labels[0, 0] == 4 and fused.source[0, 0] == 0
    assert (fused.labels[0:4, 0:6].reshape(-1)[1:] == 1).all()
    assert (fused.source[0:4, 0:6].reshape(-1)[1:] == COARSE_SOURCE).all()


def test_coarse_logits_are_upsampled_bilinearly_then_give_the_label_and_its_probability():
    logits = torch.from_numpy(np.random.default_rng(2).normal(size=(1, 4, 5, 6)).astype(np.float32))
    labels, probabilities = probabilities_and_labels(logits, (20, 24))
    upsampled = torch.nn.functional.interpolate(logits, size=(20, 24), mode="bilinear", align_corners=False)[0]
    softmax = torch.softmax(upsampled, dim=0)
    assert labels.shape == (20, 24) and labels.dtype == np.int16 and probabilities.dtype == np.float32
    assert np.array_equal(labels, softmax.argmax(dim=0).numpy())
    assert probabilities == pytest.approx(softmax.max(dim=0).values.numpy(), abs=1e-6)
