"""fp16 checkpoints: the paper's file sizes, round trip, metadata, mismatches and broken files."""

from __future__ import annotations

import pytest
import torch

from skyseg_edge.models import MODEL_NAMES, Checkpoint, create, load_checkpoint, save_checkpoint

torch.set_num_threads(2)
NUM_CLASSES = 23
CLASS_NAMES = [f"class_{i}" for i in range(NUM_CLASSES)]
#: Model sizes of the SkySeg paper, Sec. III ("Size"), in MB (10^6 bytes).
PAPER_SIZE_MB = {
    "segformer-b0": 7.5,
    "segformer-b1": 27.4,
    "segformer-b2": 54.8,
    "deeplabv3plus-mobilenetv2": 11.8,
}
SIZE_TOLERANCE = 0.02


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_fp16_file_size_matches_the_paper(name, tmp_path):
    path = tmp_path / "model.pt"
    save_checkpoint(path, create(name, NUM_CLASSES), class_names=CLASS_NAMES)
    assert path.stat().st_size / 1e6 == pytest.approx(PAPER_SIZE_MB[name], rel=SIZE_TOLERANCE)


def test_round_trip_restores_fp32_weights_in_eval_mode_and_metadata(tmp_path):
    model = create("deeplabv3plus-mobilenetv2", 4).train()
    stats = {"backbone.features.0.1.mean": torch.arange(32, dtype=torch.float64)}
    training = {"dataset": "synthetic", "epochs": 3, "lr": 0.01, "augment": ["flip", "crop"], "seed": None}
    path = tmp_path / "deeplab.pt"
    save_checkpoint(path, model, class_names=["a", "b", "c", "d"], training=training, norm_stats=stats)

    loaded = load_checkpoint(path, expected_model="deeplabv3plus-mobilenetv2", expected_num_classes=4)
    assert isinstance(loaded, Checkpoint)
    assert (loaded.model_name, loaded.num_classes) == ("deeplabv3plus-mobilenetv2", 4)
    assert loaded.class_names == ("a", "b", "c", "d")
    assert loaded.training == training
    assert loaded.norm_stats["backbone.features.0.1.mean"].dtype == torch.float32
    torch.testing.assert_close(loaded.norm_stats["backbone.features.0.1.mean"], torch.arange(32, dtype=torch.float32))
    assert not loaded.model.training
    for name, tensor in loaded.model.state_dict().items():
        original = model.state_dict()[name]
        if tensor.is_floating_point():
            assert tensor.dtype == torch.float32
            torch.testing.assert_close(tensor, original.half().float())
        else:
            assert torch.equal(tensor, original)


def test_file_is_plain_tensors_and_python_values(tmp_path):
    path = tmp_path / "b0.pt"
    save_checkpoint(path, create("segformer-b0", 2), class_names=["sky", "ground"], training={"epochs": 1})
    payload = torch.load(path, weights_only=True)
    assert payload["model_name"] == "segformer-b0" and payload["num_classes"] == 2
    assert payload["class_names"] == ["sky", "ground"]
    assert isinstance(payload["format_version"], int)
    floats = [t for t in payload["state_dict"].values() if t.is_floating_point()]
    assert floats and all(t.dtype == torch.float16 for t in floats)


def test_loaded_segformer_predicts_like_the_fp16_rounded_original(tmp_path):
    model = create("segformer-b0", 3)
    path = tmp_path / "b0.pt"
    save_checkpoint(path, model, class_names=["a", "b", "c"])
    model.load_state_dict({k: v.half().float() if v.is_floating_point() else v for k, v in model.state_dict().items()})
    pixel_values = torch.randn(1, 3, 64, 96)
    with torch.inference_mode():
        torch.testing.assert_close(load_checkpoint(path).model(pixel_values).logits, model(pixel_values).logits)


@pytest.fixture
def b0_file(tmp_path):
    path = tmp_path / "b0.pt"
    save_checkpoint(path, create("segformer-b0", 3), class_names=["a", "b", "c"])
    return path


def test_another_model_is_an_error_naming_both(b0_file):
    with pytest.raises(ValueError, match="'segformer-b0'.*expected 'deeplabv3plus-mobilenetv2'"):
        load_checkpoint(b0_file, expected_model="deeplabv3plus-mobilenetv2")


def test_another_class_count_is_an_error_naming_both(b0_file):
    with pytest.raises(ValueError, match="has 3 classes, expected 23"):
        load_checkpoint(b0_file, expected_num_classes=23)


def test_missing_file_is_an_error_with_the_path(tmp_path):
    path = tmp_path / "nowhere.pt"
    with pytest.raises(FileNotFoundError, match="nowhere.pt"):
        load_checkpoint(path)


def test_corrupt_file_is_an_error_with_the_path(b0_file):
    b0_file.write_bytes(b0_file.read_bytes()[:1000])
    with pytest.raises(ValueError, match="b0.pt"):
        load_checkpoint(b0_file)


def test_a_torch_file_that_is_not_a_checkpoint_is_an_error_with_the_path(tmp_path):
    path = tmp_path / "weights.pt"
    torch.save(create("segformer-b0", 3).state_dict(), path)
    with pytest.raises(ValueError, match="weights.pt is not a skyseg-edge checkpoint"):
        load_checkpoint(path)


def test_weights_of_the_wrong_shape_are_an_error_naming_the_model(b0_file):
    payload = torch.load(b0_file, weights_only=True)
    payload["num_classes"], payload["class_names"] = 4, ["a", "b", "c", "d"]
    torch.save(payload, b0_file)
    with pytest.raises(ValueError, match="do not fit segformer-b0 with 4 classes"):
        load_checkpoint(b0_file)


def test_class_names_must_match_the_class_count(tmp_path):
    with pytest.raises(ValueError, match="3 classes"):
        save_checkpoint(tmp_path / "x.pt", create("segformer-b0", 3), class_names=["a", "b"])


def test_training_metadata_must_be_plain_python(tmp_path):
    with pytest.raises(TypeError, match=r"training\['lr'\]"):
        save_checkpoint(
            tmp_path / "x.pt", create("segformer-b0", 1), class_names=["a"], training={"lr": torch.tensor(0.1)}
        )
    assert not (tmp_path / "x.pt").exists()
