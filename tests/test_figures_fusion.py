"""Fusion pinned to independent computations at non-integer scale factors (a 3x3 grid on the
1200x800 fused map: boxes of 400x266 or 400x267 fed from 600x400 captures): labels resized by
nearest neighbour only (no invented class ids), probabilities bilinearly, both methods per pixel."""

from __future__ import annotations

import numpy as np
import pytest

from skyseg_edge import fusion


def nearest_indices(source: int, target: int) -> np.ndarray:
    """The source index of every target index under nearest-neighbour resizing (OpenCV's rule:
    floor(i * source / target))."""
    return np.minimum((np.arange(target) * source) // target, source - 1)


def nearest(array: np.ndarray, height: int, width: int) -> np.ndarray:
    return array[nearest_indices(array.shape[0], height)][:, nearest_indices(array.shape[1], width)]


def linear_axis(source: int, target: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower index, upper index and upper weight of every target index (half-pixel centres,
    clamped at the borders)."""
    position = (np.arange(target) + 0.5) * source / target - 0.5
    position = np.clip(position, 0, source - 1)
    low = np.floor(position).astype(int)
    high = np.minimum(low + 1, source - 1)
    return low, high, position - low


def bilinear(array: np.ndarray, height: int, width: int) -> np.ndarray:
    y0, y1, wy = linear_axis(array.shape[0], height)
    x0, x1, wx = linear_axis(array.shape[1], width)
    top = array[y0][:, x0] * (1 - wx) + array[y0][:, x1] * wx
    bottom = array[y1][:, x0] * (1 - wx) + array[y1][:, x1] * wx
    return top * (1 - wy)[:, None] + bottom * wy[:, None]


def capture(rng, height=400, width=600, classes=(0, 7, 13)):
    labels = rng.choice(np.array(classes, np.int16), size=(height, width))
    probabilities = rng.random((height, width), dtype=np.float32)
    return labels, probabilities


@pytest.mark.parametrize("box", [(0, 0, 400, 267), (400, 267, 800, 533), (800, 533, 1200, 800), (5, 3, 12, 10)])
def test_labels_are_resized_by_nearest_neighbour_at_non_integer_scales(box):
    rng = np.random.default_rng(box[0] + box[1])
    labels, probabilities = capture(rng)
    coarse_labels = np.full((800, 1200), 3, np.int16)
    coarse_probabilities = np.zeros((800, 1200), np.float32)
    refinement = fusion.Refinement(box=box, labels=labels, probabilities=probabilities)
    fused = fusion.fuse_refinements(coarse_labels, coarse_probabilities, {4: refinement}, "replacement")
    x0, y0, x1, y1 = box
    inside = fused.labels[y0:y1, x0:x1]
    assert set(np.unique(inside)) <= {0, 7, 13}, "no class id may be invented at label boundaries"
    np.testing.assert_array_equal(inside, nearest(labels, y1 - y0, x1 - x0))
    np.testing.assert_allclose(fused.probabilities[y0:y1, x0:x1], bilinear(probabilities, y1 - y0, x1 - x0),
                               atol=1e-5)
    assert (fused.source[y0:y1, x0:x1] == 4).all()
    outside = np.ones((800, 1200), bool)
    outside[y0:y1, x0:x1] = False
    assert (fused.labels[outside] == 3).all() and (fused.source[outside] == fusion.COARSE_SOURCE).all()
    assert (fused.probabilities[outside] == 0).all()


def test_upscaling_a_small_refinement_repeats_labels_and_interpolates_probabilities():
    labels = np.array([[1, 2], [3, 4]], np.int16)
    probabilities = np.array([[0.0, 1.0], [0.5, 0.25]], np.float32)
    coarse_labels, coarse_probabilities = np.zeros((5, 5), np.int16), np.zeros((5, 5), np.float32)
    refinement = fusion.Refinement(box=(0, 0, 5, 3), labels=labels, probabilities=probabilities)
    fused = fusion.fuse_refinements(coarse_labels, coarse_probabilities, {0: refinement}, "replacement")
    np.testing.assert_array_equal(fused.labels[:3, :5], [[1, 1, 1, 2, 2], [1, 1, 1, 2, 2], [3, 3, 3, 4, 4]])
    np.testing.assert_allclose(fused.probabilities[:3, :5], bilinear(probabilities, 3, 5), atol=1e-6)


def test_probability_method_at_a_non_integer_scale_takes_the_more_confident_pixel():
    rng = np.random.default_rng(3)
    labels, probabilities = capture(rng, height=400, width=600)
    coarse_labels = np.full((800, 1200), 3, np.int16)
    coarse_probabilities = rng.random((800, 1200), dtype=np.float32)
    box = (400, 0, 800, 267)
    refinement = fusion.Refinement(box=box, labels=labels, probabilities=probabilities)
    fused = fusion.fuse_refinements(coarse_labels, coarse_probabilities, {2: refinement}, "probability")
    region = (slice(0, 267), slice(400, 800))
    refined_p = bilinear(probabilities, 267, 400)
    refined_l = nearest(labels, 267, 400)
    wins = refined_p > coarse_probabilities[region]
    assert 0 < wins.mean() < 1
    np.testing.assert_array_equal(fused.labels[region], np.where(wins, refined_l, 3))
    np.testing.assert_allclose(fused.probabilities[region], np.maximum(refined_p, coarse_probabilities[region]),
                               atol=1e-5)
    np.testing.assert_array_equal(fused.source[region], np.where(wins, 2, fusion.COARSE_SOURCE))


def test_ties_keep_the_coarse_label_and_later_refinements_compete_with_earlier_ones():
    coarse_labels = np.zeros((4, 8), np.int16)
    coarse_probabilities = np.full((4, 8), 0.5, np.float32)
    tie = fusion.Refinement(box=(0, 0, 4, 4), labels=np.full((4, 4), 1, np.int16),
                            probabilities=np.full((4, 4), 0.5, np.float32))
    strong = fusion.Refinement(box=(2, 0, 6, 4), labels=np.full((4, 4), 2, np.int16),
                               probabilities=np.full((4, 4), 0.8, np.float32))
    weak = fusion.Refinement(box=(4, 0, 8, 4), labels=np.full((4, 4), 3, np.int16),
                             probabilities=np.full((4, 4), 0.7, np.float32))
    fused = fusion.fuse_refinements(coarse_labels, coarse_probabilities, {0: tie, 1: strong, 2: weak})
    assert fused.labels[0].tolist() == [0, 0, 2, 2, 2, 2, 3, 3]
    assert fused.source[0].tolist() == [-1, -1, 1, 1, 1, 1, 2, 2]
    np.testing.assert_allclose(fused.probabilities[0], [0.5, 0.5, 0.8, 0.8, 0.8, 0.8, 0.7, 0.7])
    replaced = fusion.fuse_refinements(coarse_labels, coarse_probabilities, {0: tie, 1: strong, 2: weak},
                                       "replacement")
    assert replaced.labels[0].tolist() == [1, 1, 2, 2, 3, 3, 3, 3]
    assert replaced.source[0].tolist() == [0, 0, 1, 1, 2, 2, 2, 2]
    np.testing.assert_allclose(replaced.probabilities[0], [0.5, 0.5, 0.8, 0.8, 0.7, 0.7, 0.7, 0.7])


def test_output_types_and_untouched_inputs():
    coarse_labels = np.arange(12, dtype=np.int64).reshape(3, 4)
    coarse_probabilities = np.full((3, 4), 0.25, np.float64)
    labels = np.array([[9]], np.int32)
    probabilities = np.array([[0.75]], np.float64)
    refinement = fusion.Refinement(box=(1, 1, 3, 2), labels=labels, probabilities=probabilities)
    fused = fusion.fuse_refinements(coarse_labels, coarse_probabilities, {5: refinement})
    assert fused.labels.dtype == np.int16 and fused.probabilities.dtype == np.float32
    assert fused.source.dtype == np.int16 and fused.source.shape == (3, 4)
    assert fused.labels[1].tolist() == [4, 9, 9, 7]
    assert coarse_labels[1].tolist() == [4, 5, 6, 7] and (coarse_probabilities == 0.25).all()
    assert labels.tolist() == [[9]]


def test_a_refinement_at_box_size_is_pasted_as_it_is():
    labels = np.array([[1, 2, 3]], np.int16)
    probabilities = np.array([[0.9, 0.8, 0.7]], np.float32)
    refinement = fusion.Refinement(box=(0, 1, 3, 2), labels=labels, probabilities=probabilities)
    fused = fusion.fuse_refinements(np.zeros((2, 3), np.int16), np.zeros((2, 3), np.float32), {0: refinement})
    assert fused.labels.tolist() == [[0, 0, 0], [1, 2, 3]]
    np.testing.assert_array_equal(fused.probabilities[1], probabilities[0])


@pytest.mark.parametrize("box", [(-1, 0, 2, 2), (0, -1, 2, 2), (0, 0, 5, 2), (0, 0, 2, 4), (2, 0, 2, 2),
                                 (0, 2, 2, 2), (3, 0, 2, 2), (0, 3, 2, 2)])
def test_boxes_must_lie_inside_the_map_and_be_non_empty(box):
    refinement = fusion.Refinement(box=box, labels=np.zeros((2, 2), np.int16),
                                   probabilities=np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="outside"):
        fusion.fuse_refinements(np.zeros((3, 4), np.int16), np.zeros((3, 4), np.float32), {0: refinement})


def test_the_whole_map_is_a_valid_box():
    refinement = fusion.Refinement(box=(0, 0, 4, 3), labels=np.ones((3, 4), np.int16),
                                   probabilities=np.ones((3, 4), np.float32))
    fused = fusion.fuse_refinements(np.zeros((3, 4), np.int16), np.zeros((3, 4), np.float32), {0: refinement})
    assert (fused.labels == 1).all()


def test_shape_mismatches_are_errors():
    with pytest.raises(ValueError, match="coarse labels"):
        fusion.fuse_refinements(np.zeros((3, 4), np.int16), np.zeros((4, 3), np.float32), {})
    refinement = fusion.Refinement(box=(0, 0, 2, 2), labels=np.zeros((2, 2), np.int16),
                                   probabilities=np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match="refinement labels"):
        fusion.fuse_refinements(np.zeros((3, 4), np.int16), np.zeros((3, 4), np.float32), {0: refinement})
    with pytest.raises(ValueError, match="unknown fusion method 'mean'"):
        fusion.fuse_refinements(np.zeros((3, 4), np.int16), np.zeros((3, 4), np.float32), {}, "mean")
    assert fusion.FUSION_METHODS == ("replacement", "probability") and fusion.COARSE_SOURCE == -1


def test_error_messages_name_the_problem_exactly():
    def message(*args):
        with pytest.raises(ValueError) as error:
            fusion.fuse_refinements(*args)
        return str(error.value)

    labels, probabilities = np.zeros((3, 4), np.int16), np.zeros((3, 4), np.float32)
    assert message(labels, np.zeros((4, 3), np.float32), {}) == \
        "coarse labels (3, 4) and probabilities (4, 3) differ"
    assert message(labels, probabilities, {}, "mean") == \
        "unknown fusion method 'mean'; valid: replacement, probability"
    bad_shapes = fusion.Refinement(box=(0, 0, 2, 2), labels=np.zeros((2, 2), np.int16),
                                   probabilities=np.zeros((2, 3), np.float32))
    assert message(labels, probabilities, {0: bad_shapes}) == "refinement labels (2, 2) and probabilities (2, 3) differ"
    outside = fusion.Refinement(box=(0, 0, 5, 2), labels=np.zeros((2, 2), np.int16),
                                probabilities=np.zeros((2, 2), np.float32))
    assert message(labels, probabilities, {0: outside}) == "refinement box (0, 0, 5, 2) lies outside the 4x3 fused map"


def test_refinements_and_fused_maps_are_frozen():
    import dataclasses

    refinement = fusion.Refinement(box=(0, 0, 1, 1), labels=np.zeros((1, 1), np.int16),
                                   probabilities=np.zeros((1, 1), np.float32))
    fused = fusion.fuse_refinements(np.zeros((1, 1), np.int16), np.zeros((1, 1), np.float32), {0: refinement})
    for value, name in ((refinement, "box"), (fused, "labels")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(value, name, None)
