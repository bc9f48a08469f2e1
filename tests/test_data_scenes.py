"""The procedural scene generator: determinism, content, class balance, speed."""

import time

import cv2
import numpy as np
import pytest

from skyseg_edge.data import FLOODNET_CLASSES, SCENE_GSD_M, generate_scene
from skyseg_edge.data.scenes import scene_rng

C = {name: i for i, name in enumerate(FLOODNET_CLASSES)}
#: Train scenes used below; 1, 2 and 3 are flooded, 0 is not.
SCENES = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def scenes():
    return [generate_scene(0, i) for i in SCENES]


def test_a_scene_is_a_2400x1600_rgb_image_with_floodnet_labels(scenes):
    scene = scenes[0]
    assert scene.image.shape == (1600, 2400, 3) and scene.image.dtype == np.uint8
    assert scene.labels.shape == (1600, 2400) and scene.labels.dtype == np.uint8
    assert scene.labels.max() < len(FLOODNET_CLASSES)
    assert scene.class_names == FLOODNET_CLASSES
    assert scene.geo.gsd_m == SCENE_GSD_M
    assert scene.name == "synthetic-s0-0000000"


def test_generation_is_a_pure_function_of_seed_and_index(scenes):
    again = generate_scene(0, 1)
    assert np.array_equal(again.image, scenes[1].image) and np.array_equal(again.labels, scenes[1].labels)
    assert again.geo == scenes[1].geo
    other_seed = generate_scene(1, 1, (160, 240))
    assert not np.array_equal(other_seed.labels, generate_scene(0, 1, (160, 240)).labels)
    assert not np.array_equal(scenes[0].labels, scenes[1].labels)


def test_generation_does_not_touch_global_random_state():
    np.random.seed(123)
    expected = np.random.random()
    np.random.seed(123)
    generate_scene(0, 5, (200, 300))
    assert np.random.random() == expected


def test_every_class_appears_and_class_shares_are_plausible(scenes):
    counts = sum(np.bincount(s.labels.ravel(), minlength=10) for s in scenes)
    share = dict(zip(FLOODNET_CLASSES, counts / counts.sum()))
    assert all(v > 0 for v in share.values()), share
    assert 0.3 < share["grass"] < 0.65
    assert 0.05 < share["tree"] < 0.3
    assert 0.03 < share["road-non-flooded"] + share["road-flooded"] < 0.2
    assert 0.02 < share["building-non-flooded"] + share["building-flooded"] < 0.15
    assert 0.001 < share["vehicle"] < 0.01
    assert 0.0005 < share["pool"] < 0.01


def _component_sizes(mask: np.ndarray) -> np.ndarray:
    """Longest bounding-box side of each 8-connected component."""
    _, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    return np.maximum(stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT])


def test_vehicles_and_pools_are_small_objects(scenes):
    cars = np.concatenate([_component_sizes(s.labels == C["vehicle"]) for s in scenes])
    pools = np.concatenate([_component_sizes(s.labels == C["pool"]) for s in scenes])
    # Mostly single cars of 13-20 px (a 4x coarser view sees 3-5 px); touching parked cars merge.
    assert len(cars) > 100 and 12 <= np.median(cars) <= 20
    assert len(pools) > 10 and 20 <= np.median(pools) <= 60


def test_flood_turns_covered_roads_and_buildings_into_flooded_classes(scenes):
    flooded = [s for s in scenes if (s.labels == C["road-flooded"]).any()]
    assert len(flooded) >= 2
    for s in flooded:
        assert (s.labels == C["building-flooded"]).any()
        # Flooded roads lie next to water: most of them are within 10 px of a water pixel.
        near_water = cv2.dilate((s.labels == C["water"]).astype(np.uint8), np.ones((21, 21), np.uint8)) > 0
        assert near_water[s.labels == C["road-flooded"]].mean() > 0.5


def test_flooded_roads_and_roofs_look_different_from_dry_ones(scenes):
    """Muddy water over them: the mean colour moves by more than the grain of the image."""
    for dry, wet in (("road-non-flooded", "road-flooded"), ("building-non-flooded", "building-flooded")):
        dry_rgb = np.concatenate([s.image[s.labels == C[dry]] for s in scenes]).mean(0)
        wet_rgb = np.concatenate([s.image[s.labels == C[wet]] for s in scenes]).mean(0)
        assert np.linalg.norm(wet_rgb - dry_rgb) > 10, (dry, dry_rgb, wet_rgb)


def test_scenes_vary_in_colour_and_content(scenes):
    grass_rgb = np.array([s.image[s.labels == C["grass"]].mean(0) for s in scenes])
    assert np.ptp(grass_rgb, axis=0).max() > 8
    water_share = [np.mean(s.labels == C["water"]) for s in scenes]
    assert max(water_share) - min(water_share) > 0.05


def test_other_sizes_keep_the_ground_sample_distance():
    small = generate_scene(0, 3, (400, 600))
    assert small.image.shape == (400, 600, 3) and small.labels.shape == (400, 600)
    cars = _component_sizes(small.labels == C["vehicle"])
    assert len(cars) == 0 or np.median(cars) >= 12


def test_invalid_arguments_are_rejected():
    with pytest.raises(ValueError):
        generate_scene(-1, 0)
    with pytest.raises(ValueError):
        generate_scene(0, 0, (32, 32))
    with pytest.raises(ValueError):
        scene_rng(0, -3)


def test_a_scene_takes_under_two_seconds_on_one_core():
    """CPU time of this process with one OpenCV thread: what one core spends. The budget is 1 s
    (docs/data.md measures ~0.4 s); 2 s leaves room for a loaded machine, whose shared cores
    inflate CPU time too (1.1 s measured with three jobs on two cores)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        generate_scene(0, 10)  # warm-up: imports, caches
        times = []
        for i in range(11, 14):
            start = time.process_time()
            generate_scene(0, i)
            times.append(time.process_time() - start)
    finally:
        cv2.setNumThreads(threads)
    assert np.median(times) < 2.0, times
