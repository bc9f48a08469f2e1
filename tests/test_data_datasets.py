"""open_dataset: synthetic splits, and SDD / FloodNet folders written here in their layouts."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from skyseg_edge.data import FLOODNET_CLASSES, IGNORE_INDEX, SDD_CLASSES, SPLITS, CameraSetup, DatasetError, open_dataset
from skyseg_edge.data.datasets import (
    FLOODNET_NOMINAL_GEO,
    SDD_NOMINAL_GEO,
    SYNTHETIC_SPLITS,
    SyntheticDataset,
)
from skyseg_edge.data.files import read_image_header, write_label_png

HW = (40, 60)


def _image(seed: int, hw=HW) -> np.ndarray:
    """An RGB image whose top-left 16x16 block is pure red, to check the channel order."""
    rgb = np.random.default_rng(seed).integers(0, 256, (*hw, 3), dtype=np.uint8)
    rgb[:16, :16] = (255, 0, 0)
    return rgb


def _write_jpg(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 100])


def _write_labels(path: Path, labels: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), labels)


def _labels(seed: int, num_classes: int, hw=HW) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, num_classes, hw, dtype=np.uint8)


def _header_only_jpeg(path: Path) -> None:
    """A JPEG whose header is fine but whose data is not (decoding fails)."""
    ok, encoded = cv2.imencode(".jpg", np.zeros((*HW, 3), np.uint8))
    data = encoded.tobytes()
    path.write_bytes(data[: data.find(b"\xff\xda")] + b"\x00" * 64)


@pytest.fixture
def sdd(tmp_path):
    """Ten good SDD pairs plus: a missing label, a corrupt image, a label of another size, a
    palette label map, and an image that only fails when decoded."""
    root = tmp_path / "semantic_drone_dataset"
    for i in range(10):
        _write_jpg(root / "original_images" / f"{i:03d}.jpg", _image(i))
        _write_labels(root / "label_images_semantic" / f"{i:03d}.png", _labels(i, 23))
    _write_jpg(root / "original_images" / "100.jpg", _image(100))
    (root / "original_images" / "101.jpg").write_bytes(b"not a jpeg at all")
    _write_labels(root / "label_images_semantic" / "101.png", _labels(101, 23))
    _write_jpg(root / "original_images" / "102.jpg", _image(102))
    _write_labels(root / "label_images_semantic" / "102.png", _labels(102, 23, (20, 30)))
    _write_jpg(root / "original_images" / "103.jpg", _image(103))
    write_label_png(
        root / "label_images_semantic" / "103.png", _labels(103, 23), np.zeros((256, 3), np.uint8)
    )
    return tmp_path


def _bad_paths(dataset) -> dict[str, str]:
    return {Path(path).name: reason for path, reason in dataset.skipped}


def test_sdd_loads_full_resolution_rgb_scenes_with_23_classes(sdd):
    train = open_dataset(f"sdd:{sdd}", "train")
    assert train.class_names == SDD_CLASSES and train.camera == CameraSetup()
    scene = train[0]
    assert scene.image.shape == (*HW, 3) and scene.image.dtype == np.uint8
    red, green, blue = scene.image[4, 4].astype(int)
    assert red > 230 and green < 30 and blue < 30
    assert np.array_equal(scene.labels, _labels(0, 23))
    assert scene.geo == SDD_NOMINAL_GEO and scene.name == "000" and scene.class_names == SDD_CLASSES


def test_sdd_splits_are_consecutive_blocks_of_the_sorted_images(sdd):
    # 14 images: 10% (one) each for val and test, taken from the end; bad files keep their place.
    names = {split: [s.name for s in open_dataset(f"sdd:{sdd}", split)] for split in SPLITS}
    assert names == {"train": [f"{i:03d}" for i in range(10)], "val": [], "test": []}
    assert [Path(p).name for p, _ in open_dataset(f"sdd:{sdd}", "test").skipped] == ["103.png"]


def test_bad_files_are_reported_with_their_path_and_skipped(sdd):
    skipped = [entry for split in SPLITS for entry in open_dataset(f"sdd:{sdd}", split).skipped]
    bad = {Path(path).name: reason for path, reason in skipped}
    assert "no label map" in bad["100.jpg"]
    assert "unreadable image" in bad["101.jpg"]
    assert "30x20" in bad["102.png"] and "60x40" in bad["102.png"]
    assert "palette" in bad["103.png"]
    assert all(Path(path).exists() or "label" in reason for path, reason in skipped)


def test_a_file_that_fails_when_decoded_is_skipped_by_iteration_and_reported(sdd):
    root = sdd / "semantic_drone_dataset"
    _header_only_jpeg(root / "original_images" / "004.jpg")
    dataset = open_dataset(f"sdd:{sdd}", "train")
    assert len(dataset) == 10  # its header is fine
    scenes = list(dataset)
    assert [s.name for s in scenes] == ["000", "001", "002", "003", "005", "006", "007", "008", "009"]
    assert "cannot decode image" in _bad_paths(dataset)["004.jpg"]
    with pytest.raises(DatasetError, match="004.jpg"):
        dataset[4]


def test_label_values_outside_the_classes_are_reported(tmp_path):
    root = tmp_path
    _write_jpg(root / "original_images" / "a.jpg", _image(0))
    labels = _labels(0, 23)
    labels[3, 3] = 40
    _write_labels(root / "label_images_semantic" / "a.png", labels)
    dataset = open_dataset(f"sdd:{root}", "train")
    assert list(dataset) == []
    assert "[40]" in _bad_paths(dataset)["a.png"]


def test_kaggle_sdd_conflicting_label_23_is_ignored(tmp_path):
    _write_jpg(tmp_path / "original_images" / "a.jpg", _image(0))
    labels = _labels(0, 23)
    labels[3, 3] = 23
    _write_labels(tmp_path / "label_images_semantic" / "a.png", labels)
    expected = labels.copy()
    expected[3, 3] = IGNORE_INDEX
    np.testing.assert_array_equal(open_dataset(f"sdd:{tmp_path}", "train")[0].labels, expected)


def test_wrong_sdd_folder_says_what_was_expected_and_what_was_found(tmp_path):
    (tmp_path / "images").mkdir()
    (tmp_path / "readme.txt").write_text("x")
    with pytest.raises(DatasetError) as error:
        open_dataset(f"sdd:{tmp_path}", "train")
    message = str(error.value)
    assert "original_images/*.jpg" in message and "label_images_semantic/*.png" in message
    assert "found: images/, readme.txt" in message
    with pytest.raises(DatasetError, match="does not exist"):
        open_dataset(f"sdd:{tmp_path / 'nope'}", "train")


@pytest.fixture
def floodnet(tmp_path):
    for split, n in (("train", 3), ("val", 2)):
        for i in range(n):
            stem = f"{split}{i}"
            _write_jpg(tmp_path / split / f"{split}-org-img" / f"{stem}.jpg", _image(i, (30, 40)))
            _write_labels(
                tmp_path / split / f"{split}-label-img" / f"{stem}_lab.png", _labels(i, 10, (30, 40))
            )
    return tmp_path


def test_floodnet_loads_its_split_folders_with_the_400x300_camera(floodnet):
    train = open_dataset(f"floodnet:{floodnet}", "train")
    assert len(train) == 3 and train.class_names == FLOODNET_CLASSES
    assert train.camera == CameraSetup.floodnet() and train.camera.leader_hw == (300, 400)
    scene = train[2]
    assert scene.name == "train2" and scene.geo == FLOODNET_NOMINAL_GEO
    assert np.array_equal(scene.labels, _labels(2, 10, (30, 40)))
    assert [s.name for s in open_dataset(f"floodnet:{floodnet}", "val")] == ["val0", "val1"]


def test_floodnet_without_the_split_says_what_was_expected(floodnet):
    with pytest.raises(DatasetError) as error:
        open_dataset(f"floodnet:{floodnet}", "test")
    message = str(error.value)
    assert "test/test-org-img/*.jpg" in message and "test/test-label-img/*_lab.png" in message
    assert "found: train/, val/" in message


def test_floodnet_image_without_label_is_skipped(floodnet):
    _write_jpg(floodnet / "val" / "val-org-img" / "extra.jpg", _image(9, (30, 40)))
    val = open_dataset(f"floodnet:{floodnet}", "val")
    assert len(val) == 2 and "extra_lab.png" in _bad_paths(val)["extra.jpg"]


def test_synthetic_splits_use_disjoint_index_ranges():
    ranges = {}
    for split in SPLITS:
        spec = SYNTHETIC_SPLITS[split]
        ranges[split] = range(spec.first_index, spec.first_index + 1_000_000)
    assert (
        not set(ranges["train"][:3000]) & set(ranges["val"][:3000]) and ranges["val"][-1] < ranges["test"][0]
    )
    lengths = {split: len(open_dataset("synthetic", split)) for split in SPLITS}
    assert lengths == {"train": 2000, "val": 100, "test": 100}
    test = open_dataset("synthetic:7", "test")
    assert (
        isinstance(test, SyntheticDataset)
        and test.scene_index(0) == 2_000_000
        and test.scene_index(-1) == 2_000_099
    )
    assert test.camera == CameraSetup() and test.class_names == FLOODNET_CLASSES


def test_synthetic_scenes_are_generated_lazily_and_match_the_generator():
    small = SyntheticDataset(3, "val", length=2, size_hw=(160, 240))
    scenes = list(small)
    assert len(scenes) == 2 and scenes[1].name == "synthetic-s3-1000001"
    assert np.array_equal(small[1].labels, scenes[1].labels)
    assert len(open_dataset("synthetic:3:5", "val")) == 5
    with pytest.raises(IndexError):
        small[2]


@pytest.mark.parametrize(
    "spec", ["synthetic:x", "synthetic:1:2:3", "synthetic:-1", "synthetic:0:1000001", "kitti:/data", "sdd:", "floodnet"]
)
def test_bad_specs_say_what_is_accepted(spec):
    with pytest.raises(DatasetError, match="synthetic"):
        open_dataset(spec, "train")


def test_unknown_split_is_rejected():
    with pytest.raises(DatasetError, match="train, val, test"):
        open_dataset("synthetic", "validation")


def test_headers_give_sizes_without_decoding(tmp_path):
    _write_jpg(tmp_path / "a.jpg", _image(0, (33, 47)))
    ok, progressive = cv2.imencode(".jpg", _image(1, (21, 13)), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    (tmp_path / "p.jpg").write_bytes(progressive.tobytes())
    _write_labels(tmp_path / "g.png", _labels(0, 10, (12, 34)))
    assert read_image_header(tmp_path / "a.jpg").hw == (33, 47)
    assert read_image_header(tmp_path / "p.jpg").hw == (21, 13)
    header = read_image_header(tmp_path / "g.png")
    assert header.hw == (12, 34) and header.channels == 1 and not header.palette
    (tmp_path / "t.png").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(ValueError):
        read_image_header(tmp_path / "t.png")


def test_palette_label_png_keeps_class_indices(tmp_path):
    image_module = pytest.importorskip("PIL.Image")
    labels = _labels(5, 10, (37, 53))
    labels[0, 0] = 255
    colors = np.zeros((256, 3), np.uint8)
    colors[:10] = np.arange(30).reshape(10, 3) * 8
    write_label_png(tmp_path / "l.png", labels, colors)
    with image_module.open(tmp_path / "l.png") as im:
        assert im.mode == "P"
        assert np.array_equal(np.array(im), labels)
        assert im.getpalette()[:30] == colors[:10].ravel().tolist()
    assert read_image_header(tmp_path / "l.png").palette


def test_the_real_data_sets_get_their_nominal_geo_reference():
    assert (SDD_NOMINAL_GEO.origin_lat_deg, SDD_NOMINAL_GEO.origin_lon_deg, SDD_NOMINAL_GEO.gsd_m) == (47.07, 15.44, 0.01)
    assert (FLOODNET_NOMINAL_GEO.origin_lat_deg, FLOODNET_NOMINAL_GEO.origin_lon_deg,
            FLOODNET_NOMINAL_GEO.gsd_m) == (29.76, -95.37, 0.015)


def test_sdd_holds_out_10_percent_each_for_val_and_test_at_least_one_from_3_images_on():
    from skyseg_edge.data.datasets import _holdout_slices

    def sizes(n):
        return {split: len(range(n)[part]) for split, part in _holdout_slices(n).items()}

    assert sizes(400) == {"train": 320, "val": 40, "test": 40}
    assert sizes(3) == {"train": 1, "val": 1, "test": 1}
    assert sizes(2) == {"train": 2, "val": 0, "test": 0}
    assert list(range(400)[_holdout_slices(400)["test"]]) == list(range(360, 400))


# The original release of the Semantic Drone Dataset: RGB label maps and a class table.

def test_sdd_original_release_reads_rgb_label_maps_through_its_class_table(tmp_path):
    from dataset_fixtures import block_labels, write_sdd_original

    write_sdd_original(tmp_path, count=5)
    train = open_dataset(f"sdd:{tmp_path}", "train")
    assert train.class_names == SDD_CLASSES and train.camera == CameraSetup() and train.skipped == []
    assert [scene.name for scene in train] == ["000", "001", "002"]
    expected = block_labels(1, 23, (80, 120))
    expected[:5, :5] = IGNORE_INDEX  # the table's "conflicting" row: no class, ignored
    np.testing.assert_array_equal(train[1].labels, expected)
    assert train[1].geo == SDD_NOMINAL_GEO
    assert [s.name for s in open_dataset(f"sdd:{tmp_path}", "test")] == ["004"]


def test_sdd_original_release_takes_its_classes_from_the_table(tmp_path):
    from dataset_fixtures import original_rgb_labels, write_class_table, write_rgb

    folder = tmp_path / "training_set"
    table = folder / "gt" / "semantic" / "class_dict.csv"
    write_class_table(table, names=("ground", "roof", "car"), conflicting=False)
    table.write_text(table.read_text().replace("name, r, g, b", "class, r, g, b"))  # the release's own header
    labels = np.repeat(np.array([[0, 1, 2, 1]], np.uint8), 40, axis=0).repeat(10, axis=1)
    write_rgb(folder / "images" / "a.jpg", _image(0, labels.shape))
    write_rgb(folder / "gt" / "semantic" / "label_images" / "a.png", original_rgb_labels(labels, 3))
    dataset = open_dataset(f"sdd:{tmp_path}", "train")
    assert dataset.class_names == ("ground", "roof", "car")
    np.testing.assert_array_equal(dataset[0].labels, labels)


def test_sdd_original_release_colours_outside_the_table_are_reported(tmp_path):
    from dataset_fixtures import original_rgb_labels, write_rgb, write_sdd_original

    write_sdd_original(tmp_path, count=1)
    folder = tmp_path / "semantic_drone_dataset" / "training_set"
    rgb = original_rgb_labels(np.zeros((80, 120), np.uint8), 23)
    rgb[10, 10] = (1, 2, 3)
    write_rgb(folder / "gt" / "semantic" / "label_images" / "000.png", rgb)
    write_rgb(folder / "images" / "001.jpg", _image(1, (80, 120)))
    _write_labels(folder / "gt" / "semantic" / "label_images" / "001.png", np.zeros((80, 120), np.uint8))
    dataset = open_dataset(f"sdd:{tmp_path}", "train")
    assert "expected RGB colours of" in _bad_paths(dataset)["001.png"]
    with pytest.raises(DatasetError, match=r"label colours \[\(1, 2, 3\)\] are not in .*class_dict.csv"):
        dataset[0]


@pytest.mark.parametrize(("table", "message"), [
    (None, "no class table"),
    ("name, r, g, b\nroad, 1, 2\n", "row 1: expected name, r, g, b"),
    ("road, 1, 2, 300\n", "row 1: expected name, r, g, b"),
    ("road, 1, 2, 3\ncar, 1, 2, 3\n", "colour (1, 2, 3) of 'car' is given twice"),
])
def test_sdd_original_release_bad_class_table_is_one_clear_error(tmp_path, table, message):
    from dataset_fixtures import write_rgb

    folder = tmp_path / "training_set"
    write_rgb(folder / "images" / "a.jpg", _image(0))
    write_rgb(folder / "gt" / "semantic" / "label_images" / "a.png", _image(0))
    if table is not None:
        (folder / "gt" / "semantic" / "class_dict.csv").write_text(table)
    with pytest.raises(DatasetError) as error:
        open_dataset(f"sdd:{tmp_path}", "train")
    assert message in str(error.value) and "\n" not in str(error.value)


def test_sdd_original_release_without_label_maps_says_where_they_belong(tmp_path):
    from dataset_fixtures import write_rgb

    write_rgb(tmp_path / "training_set" / "images" / "a.jpg", _image(0))
    with pytest.raises(DatasetError, match="training_set/gt/semantic/label_images"):
        open_dataset(f"sdd:{tmp_path}", "train")
