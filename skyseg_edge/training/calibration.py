"""Confidence calibration: one temperature per checkpoint, fitted on the validation split.

Probability fusion keeps, pixel by pixel, the label of whichever model is more confident: the
leader's SegFormer-B1 or a follower's DeepLabv3+. Two models whose probabilities mean different
things (one more overconfident than the other) are not compared like with like. Temperature
scaling (Guo et al., "On Calibration of Modern Neural Networks", ICML 2017) divides a model's
logits by one scalar T > 0 before the softmax: its labels stay, its confidences change. T is the
one that minimises the negative log-likelihood of the true labels on validation views of the
role that flies the checkpoint (`training.views`: the leader sees whole scenes at its capture
size, a follower the grid's cells at its own), clean and unadapted. The checkpoint carries T
(`models.checkpoint`), and the pipeline takes every probability at it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from skyseg_edge.data import CameraSetup, open_dataset
from skyseg_edge.models import image_to_tensor, load_checkpoint, save_checkpoint
from skyseg_edge.progress import Progress
from skyseg_edge.training.views import VIEW_KINDS, scene_views

#: The temperatures searched: far beyond what a trained model needs either way.
MIN_TEMPERATURE, MAX_TEMPERATURE = 0.05, 20.0
#: Pixels drawn per view (seeded), enough for the NLL to three decimals.
PIXELS_PER_VIEW = 20_000
#: Golden-section steps: the bracket shrinks by 0.618 a step, to about 1e-9 of its width.
SEARCH_STEPS = 45
#: Scenes of the split whose views calibrate by default.
DEFAULT_CALIBRATION_SCENES = 16


def negative_log_likelihood(logits: torch.Tensor, labels: torch.Tensor, temperature: float) -> float:
    """Mean NLL of `labels` (N,) under softmax(logits / temperature), logits (N, C), in nats."""
    return float(F.cross_entropy(logits.double() / temperature, labels.long()))


def fit_temperature(logits: torch.Tensor, labels: torch.Tensor) -> float:
    """The temperature in [MIN_TEMPERATURE, MAX_TEMPERATURE] of least NLL: a golden-section search
    over beta = 1 / T, in which the NLL (log-sum-exp of beta * z less beta * z_label) is convex."""
    low, high = 1.0 / MAX_TEMPERATURE, 1.0 / MIN_TEMPERATURE
    ratio = (math.sqrt(5.0) - 1.0) / 2.0

    def nll(beta: float) -> float:
        return negative_log_likelihood(logits, labels, 1.0 / beta)

    a, b = high - ratio * (high - low), low + ratio * (high - low)
    nll_a, nll_b = nll(a), nll(b)
    for _ in range(SEARCH_STEPS):
        if nll_a < nll_b:
            high, b, nll_b = b, a, nll_a
            a = high - ratio * (high - low)
            nll_a = nll(a)
        else:
            low, a, nll_a = a, b, nll_b
            b = low + ratio * (high - low)
            nll_b = nll(b)
    return 1.0 / ((low + high) / 2.0)


def calibration_pixels(model: torch.nn.Module, images: np.ndarray, labels: np.ndarray, *, seed: int = 0,
                       pixels_per_view: int = PIXELS_PER_VIEW) -> tuple[torch.Tensor, torch.Tensor]:
    """Logits (N, C) and true labels (N,) at `pixels_per_view` seeded pixels of each view:
    images (V, H, W, 3) uint8, labels (V, H, W); logits bilinearly upsampled to the labels' size,
    as fusion takes them."""
    rng = np.random.default_rng(seed)
    all_logits, all_labels = [], []
    for image, view_labels in zip(images, labels):
        with torch.inference_mode():
            logits = model(image_to_tensor(np.asarray(image))).logits
        upsampled = F.interpolate(logits.float(), size=view_labels.shape, mode="bilinear", align_corners=False)[0]
        flat = upsampled.flatten(1).T  # (H * W, C)
        chosen = torch.from_numpy(rng.choice(flat.shape[0], size=min(pixels_per_view, flat.shape[0]), replace=False))
        all_logits.append(flat[chosen])
        all_labels.append(torch.from_numpy(np.asarray(view_labels).reshape(-1).astype(np.int64))[chosen])
    return torch.cat(all_logits), torch.cat(all_labels)


@dataclass(frozen=True)
class Calibration:
    """What calibrating a checkpoint found: the temperature and the NLL (nats) before and after."""

    temperature: float
    nll_before: float
    nll_after: float
    views: int
    pixels: int

    def record(self, *, dataset: str, split: str, kind: str, scenes: int) -> dict:
        """The checkpoint's `training["calibration"]` entry."""
        return {"temperature": self.temperature, "nll_before": self.nll_before, "nll_after": self.nll_after,
                "dataset": dataset, "split": split, "views": kind, "scenes": scenes, "view_count": self.views,
                "pixels": self.pixels}


def calibrate(model: torch.nn.Module, *, dataset: str, split: str, kind: str, scenes: int,
              setup: CameraSetup | None = None, show_progress: bool = False) -> Calibration:
    """Fit `model`'s temperature on the `kind` views of the first `scenes` scenes of a split."""
    if kind not in VIEW_KINDS:
        raise ValueError(f"unknown view kind {kind!r}; valid: {', '.join(VIEW_KINDS)}")
    data = open_dataset(dataset, split)
    if scenes > len(data):
        raise ValueError(f"the {split} split of {dataset} has {len(data)} scenes, fewer than the {scenes} asked for")
    setup = setup or data.camera
    logits, labels, views = [], [], 0
    with Progress(scenes, f"calibrating on {split} {kind} views", enabled=show_progress) as bar:
        for index in range(scenes):
            images, view_labels = scene_views(data[index], kind, setup)
            scene_logits, scene_labels = calibration_pixels(model.eval(), images, view_labels, seed=index)
            logits.append(scene_logits)
            labels.append(scene_labels)
            views += len(images)
            bar.update(1)
    logits, labels = torch.cat(logits), torch.cat(labels)
    temperature = fit_temperature(logits, labels)
    return Calibration(temperature, negative_log_likelihood(logits, labels, 1.0),
                       negative_log_likelihood(logits, labels, temperature), views, len(labels))


def calibrate_checkpoint(path: str | os.PathLike[str], output: str | os.PathLike[str], *, kind: str,
                         dataset: str = "synthetic", split: str = "val", scenes: int = DEFAULT_CALIBRATION_SCENES,
                         show_progress: bool = False) -> Calibration:
    """Write `path`'s checkpoint to `output` with the temperature fitted on validation views of
    `kind` (the camera of the role that flies it); weights and statistics unchanged."""
    checkpoint = load_checkpoint(path)
    found = calibrate(checkpoint.model, dataset=dataset, split=split, kind=kind, scenes=scenes,
                      show_progress=show_progress)
    training = {**checkpoint.training,
                "calibration": found.record(dataset=dataset, split=split, kind=kind, scenes=scenes)}
    save_checkpoint(output, checkpoint.model, class_names=checkpoint.class_names, training=training,
                    norm_stats=checkpoint.norm_stats, temperature=found.temperature)
    return found
