"""UAV cameras, the selection grid, label resizing and the resolution-loss measurement."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skyseg_edge.data import (
    FLOODNET_CLASSES,
    IGNORE_INDEX,
    Box,
    CameraSetup,
    box_to_fused,
    follower_capture,
    follower_labels,
    fused_ground_truth,
    generate_scene,
    leader_capture,
    leader_labels,
    resize_labels,
    selection_cells,
)
from skyseg_edge.data.resolution import follower_mosaic, format_table, leader_roundtrip, resolution_iou

SETUP = CameraSetup()


@pytest.fixture(scope="module")
def scene():
    return generate_scene(0, 1)


def test_default_setup_is_the_sdd_setting_and_floodnet_is_400x300():
    assert (SETUP.leader_hw, SETUP.follower_hw, SETUP.fused_hw, SETUP.grid, SETUP.low_cost) == (
        (400, 600),
        (400, 600),
        (800, 1200),
        (2, 2),
        False,
    )
    fn = CameraSetup.floodnet()
    assert (fn.leader_hw, fn.follower_hw, fn.fused_hw) == ((300, 400), (300, 400), (600, 800))
    assert CameraSetup(grid=(3, 4)).grid == (3, 4)
    with pytest.raises(ValueError):
        CameraSetup(leader_hw=(0, 600))


def test_selection_cells_are_row_major_halves_of_the_scene():
    cells = selection_cells((1600, 2400), (2, 2))
    assert cells == [
        Box(0, 0, 1200, 800),
        Box(1200, 0, 2400, 800),
        Box(0, 800, 1200, 1600),
        Box(1200, 800, 2400, 1600),
    ]


@settings(max_examples=60, deadline=None)
@given(h=st.integers(1, 3000), w=st.integers(1, 3000), rows=st.integers(1, 7), cols=st.integers(1, 7))
def test_selection_cells_tile_any_scene_exactly(h, w, rows, cols):
    cells = selection_cells((h, w), (rows, cols))
    assert len(cells) == rows * cols
    cover = np.zeros((h, w), np.int32)
    for cell in cells:
        cover[cell.y0 : cell.y1, cell.x0 : cell.x1] += 1
    assert (cover == 1).all()
    for r in range(rows):
        for c in range(cols):
            cell = cells[r * cols + c]
            assert cell.y0 == r * h // rows and cell.x0 == c * w // cols


def test_leader_sees_the_whole_scene_at_600x400_with_area_averaging(scene):
    image = leader_capture(scene, SETUP)
    assert image.shape == (400, 600, 3) and image.dtype == np.uint8
    assert np.array_equal(image, cv2.resize(scene.image, (600, 400), interpolation=cv2.INTER_AREA))
    assert leader_labels(scene, SETUP).shape == (400, 600)


def test_follower_sees_one_cell_with_twice_the_leaders_detail(scene):
    cell = selection_cells(scene.hw, SETUP.grid)[3]
    image = follower_capture(scene, cell, SETUP)
    assert image.shape == (400, 600, 3)
    assert np.array_equal(
        image, cv2.resize(scene.image[800:, 1200:], (600, 400), interpolation=cv2.INTER_AREA)
    )
    # Leader: 4 scene px per capture px; follower: 2.
    assert scene.hw[1] / SETUP.leader_hw[1] == 2 * cell.width / SETUP.follower_hw[1]
    with pytest.raises(ValueError):
        follower_capture(scene, Box(2000, 0, 2600, 400), SETUP)


def test_resize_labels_takes_the_label_at_each_output_pixel_centre():
    labels = np.arange(16, dtype=np.uint8).reshape(4, 4)
    assert resize_labels(labels, (2, 2)).tolist() == [[5, 7], [13, 15]]
    assert resize_labels(labels, (8, 8))[::2, ::2].tolist() == labels.tolist()
    with_ignore = np.full((6, 6), IGNORE_INDEX, np.uint8)
    assert (resize_labels(with_ignore, (3, 3)) == IGNORE_INDEX).all()


def test_fused_map_and_follower_cells_agree_exactly(scene):
    truth = fused_ground_truth(scene, SETUP)
    assert truth.shape == (800, 1200)
    for cell in selection_cells(scene.hw, SETUP.grid):
        target = box_to_fused(cell, scene.hw, SETUP.fused_hw)
        assert (target.width, target.height) == (600, 400)
        assert np.array_equal(
            follower_labels(scene, cell, SETUP), truth[target.y0 : target.y1, target.x0 : target.x1]
        )


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(50, 2000),
    w=st.integers(50, 2000),
    fh=st.integers(10, 1000),
    fw=st.integers(10, 1000),
    rows=st.integers(1, 4),
    cols=st.integers(1, 4),
)
def test_boxes_in_fused_coordinates_tile_the_fused_map(h, w, fh, fw, rows, cols):
    boxes = [box_to_fused(c, (h, w), (fh, fw)) for c in selection_cells((h, w), (rows, cols))]
    assert boxes[0].x0 == 0 and boxes[0].y0 == 0 and boxes[-1].x1 == fw and boxes[-1].y1 == fh
    assert sum(b.width * b.height for b in boxes) == fh * fw


def test_low_cost_sensor_blurs_and_adds_noise_reproducibly(scene):
    cheap = CameraSetup(low_cost=True)
    clean = leader_capture(scene, SETUP).astype(np.float32)
    a = leader_capture(scene, cheap)
    assert np.array_equal(a, leader_capture(scene, cheap))  # no rng: fixed by the scene's name
    b = leader_capture(scene, cheap, np.random.default_rng(1))
    c = leader_capture(scene, cheap, np.random.default_rng(2))
    assert not np.array_equal(b, c)
    noise_dn = np.std(b.astype(np.float32) - cv2.GaussianBlur(clean, (0, 0), 0.8))
    assert 2 < noise_dn < 10

    def sharpness(image):
        return cv2.Laplacian(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), cv2.CV_32F).var()

    blurred_only = cv2.GaussianBlur(clean, (0, 0), 0.8).astype(np.uint8)
    assert sharpness(blurred_only) < 0.6 * sharpness(clean.astype(np.uint8))
    cell = selection_cells(scene.hw, cheap.grid)[0]
    assert follower_capture(scene, cell, cheap).shape == (400, 600, 3)


def test_floodnet_setting_captures_400x300(scene):
    fn = CameraSetup.floodnet()
    assert leader_capture(scene, fn).shape == (300, 400, 3)
    cell = selection_cells(scene.hw, fn.grid)[1]
    assert follower_capture(scene, cell, fn).shape == (300, 400, 3)
    assert fused_ground_truth(scene, fn).shape == (600, 800)


#: Points of IoU that the leader's resolution alone costs, at least (measured on 20 test scenes:
#: vehicle 29.5, pool 12.9; see docs/data.md).
VEHICLE_MIN_LOSS, POOL_MIN_LOSS = 0.20, 0.08


def test_leader_resolution_loses_small_objects_while_follower_cells_keep_them():
    scenes = [generate_scene(0, 2_000_000 + i) for i in range(4)]
    result = resolution_iou(scenes, SETUP)
    iou_leader = dict(zip(FLOODNET_CLASSES, result.leader))
    iou_follower = dict(zip(FLOODNET_CLASSES, result.follower))
    assert result.scenes == 4
    assert 1 - iou_leader["vehicle"] > VEHICLE_MIN_LOSS
    assert 1 - iou_leader["pool"] > POOL_MIN_LOSS
    assert iou_follower["vehicle"] >= 0.99 and iou_follower["pool"] >= 0.99
    # Large classes survive the round trip much better than small ones.
    assert iou_leader["grass"] > 0.9 and iou_leader["water"] > 0.9
    assert "| vehicle |" in format_table(result)


def test_round_trip_and_mosaic_have_the_fused_shape(scene):
    assert leader_roundtrip(scene, SETUP).shape == (800, 1200)
    mosaic = follower_mosaic(scene, SETUP)
    assert mosaic.shape == (800, 1200) and not (mosaic == IGNORE_INDEX).any()
