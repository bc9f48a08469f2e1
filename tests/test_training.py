"""Training: augmentations, class weights, the schedule, and tiny real training runs (checkpoint,
source statistics, resume that continues exactly, determinism from the seed)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
import torch

from skyseg_edge.data import FLOODNET_CLASSES
from skyseg_edge.models import load_checkpoint
from skyseg_edge.training import TrainConfig, train
from skyseg_edge.training.augment import IGNORE_INDEX, AugmentConfig, augment
from skyseg_edge.training.trainer import class_weights, learning_rate

#: Geometry only: no colour change, blur or noise, so pixels can be traced through the transform.
GEOMETRY_ONLY = AugmentConfig(crop_hw=(48, 64), scale_range=(1.0, 1.0), brightness=0.0, contrast=0.0, saturation=0.0,
                              hue_deg=0.0, blur_probability=0.0, noise_probability=0.0)


def _labelled_grey_image(rng: np.random.Generator, hw=(90, 120)) -> tuple[np.ndarray, np.ndarray]:
    """Labels 0..9 and a grey image whose value is 20 x label: grey survives the HSV round trip."""
    labels = rng.integers(0, 10, hw).astype(np.uint8)
    return np.repeat((labels * 20)[..., None], 3, axis=2), labels


def test_augment_moves_image_and_labels_together():
    rng = np.random.default_rng(1)
    for _ in range(20):
        image, labels = _labelled_grey_image(rng)
        out_image, out_labels = augment(image, labels, GEOMETRY_ONLY, rng)
        assert out_image.shape == (48, 64, 3) and out_image.dtype == np.uint8
        assert out_labels.shape == (48, 64)
        np.testing.assert_array_equal(out_image[..., 0], out_labels * 20)


def test_augment_pads_small_views_with_ignore_labels_and_is_seeded():
    image, labels = _labelled_grey_image(np.random.default_rng(2), hw=(30, 40))
    config = dataclasses.replace(GEOMETRY_ONLY, crop_hw=(64, 64))
    out_image, out_labels = augment(image, labels, config, np.random.default_rng(3))
    assert out_labels.shape == (64, 64)
    assert (out_labels == IGNORE_INDEX).sum() == 64 * 64 - 30 * 40
    again = augment(image, labels, AugmentConfig(crop_hw=(64, 64)), np.random.default_rng(4))
    same = augment(image, labels, AugmentConfig(crop_hw=(64, 64)), np.random.default_rng(4))
    for a, b in zip(again, same):
        np.testing.assert_array_equal(a, b)


def test_class_weights_favour_rare_classes_within_bounds():
    labels = np.zeros((4, 50, 50), dtype=np.uint8)
    labels[:, :, :25] = 1           # half of the pixels
    labels[:, :5, 25:30] = 2        # 1% of the pixels
    labels[:, 40:, 40:] = IGNORE_INDEX
    weights = class_weights(labels, num_classes=4)
    assert weights[2] > weights[0] and weights[2] > weights[1]
    assert weights[3] == 1.0        # absent classes keep weight 1
    assert float(weights.min()) >= 0.5 and float(weights.max()) <= 4.0


def test_learning_rate_warms_up_then_decays_to_zero():
    config = TrainConfig(steps=100, warmup_steps=10, lr=1e-3)
    assert learning_rate(0, config) == pytest.approx(1e-4)
    assert learning_rate(9, config) == pytest.approx(1e-3)
    assert learning_rate(10, config) == pytest.approx(1e-3)
    assert learning_rate(55, config) == pytest.approx(5e-4)
    assert learning_rate(100, config) == 0.0


def _tiny(tmp_path, role: str, name: str, **changes) -> TrainConfig:
    """A few steps on one training scene: enough to exercise every part of training."""
    config = TrainConfig(role=role, steps=4, batch_size=2, crop_hw=(64, 64), warmup_steps=1, train_scenes=1,
                         val_scenes=1, stats_views=2, val_every=2, checkpoint_every=2, threads=1,
                         cache_dir=str(tmp_path / "views"), work_dir=str(tmp_path / name),
                         out=str(tmp_path / f"{name}.pt"))
    return dataclasses.replace(config, **changes)


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    """follower: 4 steps straight; the same as 2 steps, then resumed to 4; leader: 4 steps."""
    tmp_path = tmp_path_factory.mktemp("training")
    straight = _tiny(tmp_path, "follower", "straight")
    summary = train(straight, show_progress=False)
    resumed = _tiny(tmp_path, "follower", "resumed")
    train(dataclasses.replace(resumed, steps=2), show_progress=False)
    resumed_summary = train(resumed, resume=True, show_progress=False)
    leader = _tiny(tmp_path, "leader", "leader")
    leader_summary = train(leader, show_progress=False)
    return {"tmp": tmp_path, "straight": (straight, summary), "resumed": (resumed, resumed_summary),
            "leader": (leader, leader_summary)}


def test_training_writes_a_checkpoint_with_metadata_and_bn_source_statistics(tiny_runs):
    config, summary = tiny_runs["straight"]
    checkpoint = load_checkpoint(config.out)
    assert checkpoint.model_name == "deeplabv3plus-mobilenetv2"
    assert checkpoint.class_names == tuple(FLOODNET_CLASSES)
    assert checkpoint.training["role"] == "follower" and checkpoint.training["steps"] == 4
    assert set(summary["val_iou_per_class"]) == set(FLOODNET_CLASSES)
    assert 0.0 <= summary["val_miou"] <= 100.0
    bn_names = {name for name, m in checkpoint.model.named_modules() if isinstance(m, torch.nn.BatchNorm2d)}
    recorded = {key.rsplit(".", 1)[0] for key in checkpoint.norm_stats}
    assert recorded and recorded <= bn_names  # every BN but the 1x1 image-pooling one (no batch-1 statistics)
    assert len(bn_names - recorded) <= 1
    state = torch.load(config.state_path, map_location="cpu", weights_only=False)
    assert [r["step"] for r in state["history"]] == [1, 2, 3, 4]
    assert [r["step"] for r in state["history"] if "val_miou" in r] == [2, 4]


def test_leader_training_records_layernorm_source_statistics(tiny_runs):
    config, _ = tiny_runs["leader"]
    checkpoint = load_checkpoint(config.out)
    assert checkpoint.model_name == "segformer-b1"
    ln_names = {name for name, m in checkpoint.model.named_modules() if isinstance(m, torch.nn.LayerNorm)}
    assert {key.rsplit(".", 1)[0] for key in checkpoint.norm_stats} == ln_names
    assert all(key.endswith((".mean", ".var")) for key in checkpoint.norm_stats)


def test_resumed_training_equals_training_straight_through(tiny_runs):
    (straight, summary), (resumed, resumed_summary) = tiny_runs["straight"], tiny_runs["resumed"]
    a = torch.load(straight.state_path, map_location="cpu", weights_only=False)
    b = torch.load(resumed.state_path, map_location="cpu", weights_only=False)
    assert [r["loss"] for r in a["history"]] == [r["loss"] for r in b["history"]]
    for key, value in a["model"].items():
        torch.testing.assert_close(b["model"][key], value, rtol=0, atol=0, msg=key)
    assert summary["val_miou"] == resumed_summary["val_miou"]


def test_resume_refuses_a_changed_configuration(tiny_runs):
    config, _ = tiny_runs["straight"]
    with pytest.raises(ValueError, match="batch_size"):
        train(dataclasses.replace(config, batch_size=3, steps=6), resume=True, show_progress=False)


def test_train_command_refuses_an_unknown_role():
    completed = subprocess.run([sys.executable, "-m", "skyseg_edge", "train", "pilot"], capture_output=True, text=True)
    assert completed.returncode == 2
    assert "invalid choice: 'pilot'" in completed.stderr and "follower-segformer" in completed.stderr


def _markdown_rows(text: str, header_start: str) -> list[list[str]]:
    """The body rows of the first Markdown table whose header row starts with `header_start`."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip().strip("*`") for cell in line.strip("|").split("|")])
    return rows


def _training_doc() -> str:
    from pathlib import Path

    return (Path(__file__).parents[1] / "docs" / "training.md").read_text()


def _check_validation_table(text: str, header_start: str, checkpoints: dict) -> None:
    """The validation table under `header_start`: one column per role, classes then mIoU."""
    rows = _markdown_rows(text, header_start)
    assert [row[0] for row in rows] == [*FLOODNET_CLASSES, "mIoU"]
    for row in rows:
        for role, value in zip(checkpoints, row[1:]):
            summary = checkpoints[role].training
            measured = summary["val_miou"] if row[0] == "mIoU" else summary["val_iou_per_class"][row[0]]
            assert measured == float(value), (role, row[0])


def test_the_shipped_checkpoints_are_what_docs_training_says():
    from skyseg_edge.commands.train import ROLE_DEFAULTS
    from skyseg_edge.models import DEFAULT_WEIGHTS

    text = _training_doc()
    roles = ("leader", "follower", "follower-segformer")
    checkpoints = {role: load_checkpoint(DEFAULT_WEIGHTS[role]) for role in roles}
    _check_validation_table(text, "| class | leader SegFormer-B1", checkpoints)
    # Steps and training time of each role, and the defaults `train all` uses.
    for role, steps, seconds in _markdown_rows(text, "| role | steps | training time"):
        summary = checkpoints[role].training
        assert summary["steps"] == int(steps) and round(summary["train_time_s"]) == int(seconds.split()[0])
        defaults = dataclasses.replace(TrainConfig(role=role), **ROLE_DEFAULTS[role])
        assert defaults.steps == int(steps) and summary["config"]["lr"] == defaults.lr
    assert {role: TrainConfig(role=role, **ROLE_DEFAULTS[role]).lr for role in roles} == {
        "leader": 6e-4, "follower": 1e-3, "follower-segformer": 6e-4}
    # File sizes in MB.
    for role, _, file, _ in _markdown_rows(text, "| role | model | file"):
        name, size = file.split(" (")
        assert DEFAULT_WEIGHTS[role].name == name.strip("`")
        assert f"{DEFAULT_WEIGHTS[role].stat().st_size / 1e6:.1f} MB)" == size


def test_each_world_flies_and_trains_its_own_shipped_checkpoints():
    """The suburban world (and SDD, FloodNet) default to the package's weights/, the world of
    districts to weights/districts/: the models fine-tuned on it, shipped."""
    from skyseg_edge.models import DEFAULT_WEIGHTS, shipped_weights
    from skyseg_edge.models.shipped import ships_weights_for

    assert ships_weights_for("synthetic:3") and ships_weights_for("districts:0:8")
    assert not ships_weights_for("floodnet:/data/floodnet") and not ships_weights_for("sdd:/data/sdd")
    for role, path in DEFAULT_WEIGHTS.items():
        assert shipped_weights(role) == shipped_weights(role, "synthetic:3") == path
        assert shipped_weights(role, "floodnet:/data/floodnet") == path
        districts = shipped_weights(role, "districts:0:8")
        assert (districts.parent.name, districts.name) == ("districts", path.name)
        assert TrainConfig(role=role, dataset="districts").output_path == districts
        assert load_checkpoint(districts).training["dataset"] == "districts"


def test_the_district_checkpoints_are_what_docs_training_says():
    """Fine-tuned (`--init`) from another checkpoint, calibrated: validation table, the file
    each started from, steps and training time of its last round, temperatures."""
    from skyseg_edge.models import DEFAULT_WEIGHTS, shipped_weights

    text = _training_doc()
    checkpoints = {role: load_checkpoint(shipped_weights(role, "districts")) for role in DEFAULT_WEIGHTS}
    _check_validation_table(text, "| class | districts leader SegFormer-B1", checkpoints)
    rows = _markdown_rows(text, "| districts role | fine-tuned from | steps | training time")
    assert [row[0] for row in rows] == list(DEFAULT_WEIGHTS)
    for role, init, steps, seconds, temperature in rows:
        checkpoint = checkpoints[role]
        assert checkpoint.training["init"]["path"] == init
        assert checkpoint.training["steps"] == int(steps)
        assert round(checkpoint.training["train_time_s"]) == int(seconds.split()[0])
        assert f"{checkpoint.temperature:.3f}" == temperature
