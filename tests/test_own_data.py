"""Bring your own data: `train --dataset` on tiny SDD (both layouts) and FloodNet folders writes
checkpoints with the data set's classes and camera (two of them starting from `--init` files),
a swarm flies them over `--dataset sdd:PATH`, and a checkpoint of other classes is one clear
error at every node's start-up."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from dataset_fixtures import write_floodnet, write_sdd_kaggle, write_sdd_original
from skyseg_edge.data import FLOODNET_CLASSES, SDD_CLASSES
from skyseg_edge.models import load_checkpoint
from swarm_support import processes_mentioning

pytestmark = pytest.mark.slow


def skyseg_edge(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(["nice", sys.executable, "-m", "skyseg_edge", *args], capture_output=True, text=True,
                          timeout=timeout)


def train(tmp, role: str, spec: str, name: str, *init: str) -> subprocess.CompletedProcess:
    """A few steps on one scene: enough to exercise every part of training."""
    return skyseg_edge("train", role, "--dataset", spec, "--steps", "2", "--batch-size", "2", "--crop", "64x64",
                       "--train-scenes", "1", "--val-scenes", "1", "--val-every", "2", "--checkpoint-every", "2",
                       "--threads", "1", "--cache-dir", str(tmp / "views"), "--work-dir", str(tmp / "work" / name),
                       "--output", str(tmp / f"{name}.pt"), "--quiet", *init)


def pretrained_files(tmp) -> dict[str, str]:
    """What --init takes, with random weights: a MiT-b1 encoder folder as transformers writes it
    (SegformerForImageClassification, save_pretrained) and a torchvision mobilenet_v2 state dict."""
    transformers = pytest.importorskip("transformers")
    from test_models_pretrained import hf_config, torchvision_mobilenet_v2_state_dict

    torch.manual_seed(0)
    transformers.SegformerForImageClassification(hf_config("segformer-b1", num_labels=1000)).save_pretrained(
        tmp / "mit-b1")
    torch.save(torchvision_mobilenet_v2_state_dict(), tmp / "mobilenet_v2.pth")
    return {"leader": str(tmp / "mit-b1"), "follower": str(tmp / "mobilenet_v2.pth")}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Data sets in the three layouts and checkpoints trained on them."""
    tmp = tmp_path_factory.mktemp("own-data")
    specs = {"kaggle": f"sdd:{write_sdd_kaggle(tmp / 'kaggle', count=4)}",
             "original": f"sdd:{write_sdd_original(tmp / 'original', count=4)}",
             "floodnet": f"floodnet:{write_floodnet(tmp / 'floodnet')}"}
    init = pretrained_files(tmp)
    runs = {"kaggle-leader": train(tmp, "leader", specs["kaggle"], "kaggle-leader", "--init", init["leader"]),
            "original-follower": train(tmp, "follower", specs["original"], "original-follower"),
            "floodnet-follower": train(tmp, "follower", specs["floodnet"], "floodnet-follower",
                                       "--init", init["follower"])}
    return tmp, specs, runs


@pytest.mark.parametrize(("name", "model", "classes", "leader_hw", "init"), [
    ("kaggle-leader", "segformer-b1", SDD_CLASSES, [400, 600], "transformers segformer encoder"),
    ("original-follower", "deeplabv3plus-mobilenetv2", SDD_CLASSES, [400, 600], None),
    ("floodnet-follower", "deeplabv3plus-mobilenetv2", FLOODNET_CLASSES, [300, 400],
     "torchvision mobilenet_v2 backbone"),
])
def test_train_on_a_data_set_folder_takes_its_classes_and_camera(trained, name, model, classes, leader_hw, init):
    tmp, specs, runs = trained
    assert runs[name].returncode == 0, runs[name].stderr
    assert f"wrote {tmp / name}.pt" in runs[name].stdout
    checkpoint = load_checkpoint(tmp / f"{name}.pt")
    assert checkpoint.model_name == model and checkpoint.class_names == tuple(classes)
    assert checkpoint.training["dataset"] == specs[name.split("-")[0]]
    assert checkpoint.training["camera"]["leader_hw"] == leader_hw
    assert checkpoint.training["steps"] == 2 and set(checkpoint.training["val_iou_per_class"]) == set(classes)
    assert checkpoint.norm_stats
    assert (checkpoint.training["init"] or {}).get("kind") == init


@pytest.mark.parametrize("layout", ["original", "kaggle"])
def test_a_swarm_flies_checkpoints_trained_on_sdd(trained, layout):
    """The leader trained on Kaggle's layout, the follower on the original release's: both fly
    over either layout (the same 23 classes)."""
    tmp, specs, runs = trained
    out = tmp / f"mission-{layout}"
    completed = skyseg_edge("swarm", "--dataset", specs[layout], "--split", "train", "--frames", "1",
                            "--followers", "1", "--out", str(out), "--quiet", "--no-pictures",
                            "--leader-weights", str(tmp / "kaggle-leader.pt"),
                            "--follower-weights", str(tmp / "original-follower.pt"), timeout=400)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 1 and summary["frames_complete"] == 1
    assert list(summary["iou_per_class"]) == list(SDD_CLASSES)
    assert summary["fused_shape"] == [800, 1200]
    assert not processes_mentioning(str(out))


def one_error_line(stderr: str) -> str:
    lines = stderr.splitlines()
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in stderr, stderr
    return lines[0]


@pytest.mark.parametrize("command", ["swarm", "leader", "follower"])
def test_a_checkpoint_of_other_classes_is_one_clear_error_at_start_up(trained, command):
    tmp, specs, _ = trained
    out = tmp / f"refused-{command}"
    node = ["--id", "1"] if command == "follower" else ["--frames", "1", "--out", str(out)]
    weights = "--follower-weights" if command == "follower" else "--leader-weights"
    checkpoint = tmp / ("floodnet-follower.pt" if command == "follower" else "kaggle-leader.pt")
    spec = specs["original"] if command == "follower" else specs["floodnet"]
    completed = skyseg_edge(command, *node, "--followers", "1", "--dataset", spec, "--split", "train",
                            weights, str(checkpoint), timeout=120)
    assert completed.returncode == 2
    line = one_error_line(completed.stderr)
    classes = (10, 23) if command == "follower" else (23, 10)
    assert f"argument {weights}: {checkpoint} segments {classes[0]} classes but {spec} has {classes[1]}" in line
    assert not out.exists()  # refused before anything flew


def test_the_shipped_checkpoints_are_refused_for_sdd_with_what_to_do(trained):
    _, specs, _ = trained
    completed = skyseg_edge("swarm", "--dataset", specs["kaggle"], "--split", "train", "--frames", "1",
                            "--followers", "1", timeout=120)
    assert completed.returncode == 2
    line = one_error_line(completed.stderr)
    assert "the shipped leader checkpoint" in line and "segments 10 classes" in line and "has 23" in line
    assert f"skyseg-edge train leader --dataset {specs['kaggle']} --output FILE" in line


def test_train_on_another_data_set_needs_an_output_file(trained):
    _, specs, _ = trained
    completed = skyseg_edge("train", "follower", "--dataset", specs["floodnet"], timeout=120)
    assert completed.returncode == 2
    assert "argument --output: name the checkpoint file" in one_error_line(completed.stderr)


def test_init_that_does_not_fit_the_role_is_one_clear_error_before_any_view_is_rendered(tmp_path):
    spec = f"floodnet:{write_floodnet(tmp_path / 'floodnet')}"
    (tmp_path / "mit-b1").mkdir()
    completed = skyseg_edge("train", "follower", "--dataset", spec, "--init", str(tmp_path / "mit-b1"),
                            "--output", str(tmp_path / "a.pt"), "--cache-dir", str(tmp_path / "views"),
                            "--work-dir", str(tmp_path / "work"), timeout=120)
    assert completed.returncode == 2
    line = one_error_line(completed.stderr)
    assert "argument --init: deeplabv3plus-mobilenetv2 starts from torchvision's mobilenet_v2 weights file" in line
    assert not (tmp_path / "views").exists() and not (tmp_path / "a.pt").exists()


def test_the_class_check_warns_on_other_names_and_leaves_unreadable_files_to_the_model_load(tmp_path, caplog):
    from skyseg_edge.arguments import UsageError
    from skyseg_edge.data import open_dataset
    from skyseg_edge.models import create, save_checkpoint
    from skyseg_edge.nodes.options import check_checkpoint_classes

    spec = f"floodnet:{write_floodnet(tmp_path / 'floodnet')}"
    dataset = open_dataset(spec, "train")
    renamed = tmp_path / "renamed.pt"
    save_checkpoint(renamed, create("segformer-b0", 10), class_names=[f"class-{i}" for i in range(10)])
    with caplog.at_level("WARNING"):
        check_checkpoint_classes("--leader-weights", str(renamed), "leader", dataset, spec)
    assert "names its 10 classes class-0, class-1" in caplog.text and "background, building-flooded" in caplog.text
    other = tmp_path / "other.pt"
    save_checkpoint(other, create("segformer-b0", 3), class_names=["a", "b", "c"])
    with pytest.raises(UsageError, match=f"{other} segments 3 classes but {spec} has 10"):
        check_checkpoint_classes("--leader-weights", str(other), "leader", dataset, spec)
    (tmp_path / "corrupt.pt").write_bytes(b"not a checkpoint")
    check_checkpoint_classes("--leader-weights", str(tmp_path / "corrupt.pt"), "leader", dataset, spec)
