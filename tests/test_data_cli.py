"""`skyseg-edge scenes`: files, metadata and preview for a few small scenes."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from skyseg_edge.data import FLOODNET_CLASSES, generate_scene, palette


def test_scenes_command_writes_images_labels_metadata_and_preview(tmp_path):
    out = tmp_path / "scenes"
    command = [
        sys.executable,
        "-m",
        "skyseg_edge",
        "scenes",
        "--count",
        "2",
        "--seed",
        "4",
        "--split",
        "val",
        "--size",
        "480x320",
        "--out",
        str(out),
    ]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "2 scenes, generation" in result.stdout

    metadata = json.loads((out / "metadata.json").read_text())
    assert metadata["class_names"] == list(FLOODNET_CLASSES)
    assert metadata["palette"] == palette(10).tolist()
    assert metadata["scene_hw"] == [320, 480] and metadata["split"] == "val"
    first = metadata["scenes"][0]
    assert first["name"] == "synthetic-s4-1000000" and first["index"] == 1_000_000
    assert abs(sum(first["class_share"].values()) - 1) < 1e-3
    assert set(first["geo"]) == {"origin_lat_deg", "origin_lon_deg", "gsd_m"}

    expected = generate_scene(4, 1_000_000, (320, 480))
    image = cv2.cvtColor(cv2.imread(str(out / first["image"])), cv2.COLOR_BGR2RGB)
    assert np.array_equal(image, expected.image)
    image_module = pytest.importorskip("PIL.Image")
    with image_module.open(out / first["labels"]) as labels:
        assert labels.mode == "P"
        assert np.array_equal(np.array(labels), expected.labels)

    preview = cv2.imread(str(out / "preview.png"))
    assert preview.shape[1] == 1200 and preview.shape[0] > 800  # two rows of image | labels, a legend


def test_scenes_command_is_listed_and_rejects_bad_sizes(tmp_path):
    help_text = subprocess.run(
        [sys.executable, "-m", "skyseg_edge", "--help"], capture_output=True, text=True, timeout=60
    ).stdout
    assert "scenes" in help_text
    bad = subprocess.run(
        [sys.executable, "-m", "skyseg_edge", "scenes", "--size", "20x10", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "64x64" in bad.stderr


def test_scenes_command_writes_the_world_of_districts_and_refuses_an_unknown_world(tmp_path):
    out = tmp_path / "districts"
    command = [sys.executable, "-m", "skyseg_edge", "scenes", "--count", "1", "--world", "districts", "--split",
               "val", "--size", "480x320", "--preview", "0", "--out", str(out)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    metadata = json.loads((out / "metadata.json").read_text())
    first = metadata["scenes"][0]
    assert metadata["world"] == "districts" and first["name"] == "districts-s0-1000000"
    expected = generate_scene(0, 1_000_000, (320, 480), world="districts")
    image_module = pytest.importorskip("PIL.Image")
    with image_module.open(out / first["labels"]) as labels:
        assert np.array_equal(np.array(labels), expected.labels)

    bad = subprocess.run([*command[:7], "city", "--out", str(tmp_path / "city")], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "argument --world: unknown world 'city'; valid: suburban, districts" in bad.stderr
    assert not (tmp_path / "city").exists()
