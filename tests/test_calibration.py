"""Confidence calibration: the fitted temperature, the checkpoint that carries it, the
probabilities the pipeline takes at it, and `skyseg-edge models calibrate`."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from skyseg_edge.data import FLOODNET_CLASSES
from skyseg_edge.models import create, load_checkpoint, save_checkpoint
from skyseg_edge.pipeline import FollowerModel, follower_step, probabilities_and_labels
from skyseg_edge.training.calibration import fit_temperature, negative_log_likelihood
from swarm_support import random_weights


def labelled_logits(true_temperature: float, n: int = 20_000, classes: int = 6, seed: int = 0):
    """Logits z (n, classes) and labels drawn from softmax(z / true_temperature): a model whose
    confidences are right at that temperature."""
    generator = torch.Generator().manual_seed(seed)
    logits = 3.0 * torch.randn(n, classes, generator=generator, dtype=torch.float64)
    labels = torch.multinomial(torch.softmax(logits / true_temperature, dim=1), 1, generator=generator)[:, 0]
    return logits, labels


@pytest.mark.parametrize("true_temperature", [0.5, 1.0, 2.5])
def test_the_fitted_temperature_is_the_one_the_labels_were_drawn_at(true_temperature):
    logits, labels = labelled_logits(true_temperature)
    fitted = fit_temperature(logits, labels)
    assert fitted == pytest.approx(true_temperature, rel=0.05)
    for other in (fitted * 0.8, fitted * 1.25):
        assert negative_log_likelihood(logits, labels, fitted) < negative_log_likelihood(logits, labels, other)


def test_the_nll_is_the_mean_of_minus_log_the_labels_probability():
    logits = torch.tensor([[2.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    labels = torch.tensor([0, 0])
    p0, p1 = 1 / (1 + math.exp(-1.0)), 1 / (1 + math.exp(0.5))  # at T = 2: softmax of (1, 0) and (0, 0.5)
    assert negative_log_likelihood(logits, labels, 2.0) == pytest.approx(-(math.log(p0) + math.log(p1)) / 2)


def test_probabilities_are_taken_at_the_temperature_and_labels_stay():
    logits = torch.randn(1, 5, 7, 9, generator=torch.Generator().manual_seed(1))
    labels, at_one = probabilities_and_labels(logits, (14, 18))
    hot_labels, at_two = probabilities_and_labels(logits, (14, 18), temperature=2.0)
    upsampled = torch.nn.functional.interpolate(logits, size=(14, 18), mode="bilinear", align_corners=False)[0]
    np.testing.assert_array_equal(hot_labels, labels)
    np.testing.assert_allclose(at_two, torch.softmax(upsampled.double() / 2.0, dim=0).max(dim=0).values.numpy(),
                               rtol=1e-5)
    np.testing.assert_allclose(at_one, torch.softmax(upsampled.double(), dim=0).max(dim=0).values.numpy(), rtol=1e-5)
    assert (at_two < at_one).all(), "a temperature above 1 lowers every confidence"


def test_a_checkpoint_carries_its_temperature_and_an_old_one_reads_as_one(tmp_path):
    model = create("deeplabv3plus-mobilenetv2", len(FLOODNET_CLASSES))
    save_checkpoint(tmp_path / "hot.pt", model, class_names=FLOODNET_CLASSES, temperature=1.7)
    assert load_checkpoint(tmp_path / "hot.pt").temperature == 1.7
    payload = torch.load(tmp_path / "hot.pt", weights_only=True)
    del payload["temperature"]
    torch.save(payload, tmp_path / "old.pt")
    assert load_checkpoint(tmp_path / "old.pt").temperature == 1.0
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="the temperature must be a positive finite number"):
            save_checkpoint(tmp_path / "bad.pt", model, class_names=FLOODNET_CLASSES, temperature=bad)
        payload["temperature"] = bad
        torch.save(payload, tmp_path / "bad.pt")
        with pytest.raises(ValueError, match="its temperature must be a positive finite number"):
            load_checkpoint(tmp_path / "bad.pt")


def test_a_follower_takes_its_probabilities_at_its_checkpoints_temperature(tmp_path):
    _, follower = random_weights(tmp_path)
    checkpoint = load_checkpoint(follower)
    hot_path = tmp_path / "hot.pt"
    save_checkpoint(hot_path, checkpoint.model, class_names=checkpoint.class_names,
                    norm_stats=checkpoint.norm_stats, temperature=3.0)
    image = np.random.default_rng(0).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    plain = follower_step(FollowerModel(load_checkpoint(follower), adapt=False), image)
    hot = follower_step(FollowerModel(load_checkpoint(hot_path), adapt=False), image)
    np.testing.assert_array_equal(hot.labels, plain.labels)
    assert (hot.probabilities <= plain.probabilities + 1e-7).all() and (hot.probabilities < plain.probabilities).any()


@pytest.mark.slow
def test_models_calibrate_writes_the_checkpoint_with_its_fitted_temperature_and_the_same_weights(tmp_path):
    _, follower = random_weights(tmp_path)
    output = tmp_path / "calibrated.pt"
    completed = subprocess.run(
        [sys.executable, "-m", "skyseg_edge", "models", "calibrate", str(follower), "--views", "follower",
         "--output", str(output), "--scenes", "1", "--threads", "1"],
        capture_output=True, text=True, timeout=600)
    assert completed.returncode == 0, completed.stderr
    calibrated, original = load_checkpoint(output), load_checkpoint(follower)
    record = calibrated.training["calibration"]
    assert calibrated.temperature == record["temperature"] and record["split"] == "val"
    assert record["nll_after"] <= record["nll_before"] and record["view_count"] == 4
    assert f"temperature {calibrated.temperature:.3f}" in completed.stdout
    for name, tensor in original.model.state_dict().items():
        assert torch.equal(calibrated.model.state_dict()[name], tensor), name
    refused = subprocess.run(
        [sys.executable, "-m", "skyseg_edge", "models", "calibrate", str(follower), "--views", "follower",
         "--output", str(output), "--split", "test"], capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "invalid choice: 'test'" in refused.stderr
