"""What a follower's robust BN layers normalise with, measured on clean validation views.

    python -m bench bn_normalisation [--quick] [--follower-weights PATH] [--threads 2]
    python -m bench.bn_normalisation [--views 48] [--weights PATH] [--threads 2]

The shipped DeepLabv3+ (or the given checkpoint) over the first 48 follower views (--views; the
suite's --quick: 12) of the synthetic validation split, as one stream (adaptation carries over
from view to view, no peers), mIoU %:

- `trained`: the model as trained, eval mode;
- `rotta-source-frozen` / `rotta-source`: RoTTA's rule (normalise with the running statistics),
  running statistics starting from the recorded per-image source statistics, frozen / adapting;
- `rotta-trained`: RoTTA's rule starting from the trained statistics;
- `shifted-frozen` / `shifted`: the project's rule (the trained statistics moved by the shift of
  the running statistics from the source ones), frozen / adapting.

RoTTA's rule is the project's rule with the trained statistics set to the source ones.
"""

from __future__ import annotations

import argparse
import copy

import numpy as np
import torch
from torch.nn import functional as F

from bench.harness import Options, markdown_table
from skyseg_edge.adapt import adapt_batch_norms
from skyseg_edge.metrics import ConfusionAccumulator
from skyseg_edge.models import DEFAULT_WEIGHTS, image_to_tensor, load_checkpoint
from skyseg_edge.training.views import build_views

NAME = "bn_normalisation"
TITLE = "Robust BN: what a follower's BN layers normalise with"

VIEWS = 48
QUICK_VIEWS = 12
VARIANTS = ("trained", "rotta-source-frozen", "rotta-source", "rotta-trained", "shifted-frozen", "shifted")


def stream_miou(model: torch.nn.Module, views, count: int, num_classes: int) -> float:
    confusion = ConfusionAccumulator(num_classes)
    with torch.inference_mode():
        for image, labels in zip(views.images[:count], views.labels[:count]):
            logits = model(image_to_tensor(np.asarray(image))).logits
            logits = F.interpolate(logits, size=labels.shape, mode="bilinear", align_corners=False)
            confusion.add(logits[0].argmax(dim=0).numpy(), np.asarray(labels))
    return round(100.0 * confusion.miou(), 2)


def variant_model(checkpoint, variant: str) -> torch.nn.Module:
    model = copy.deepcopy(checkpoint.model)
    if variant == "trained":
        return model
    adaptation = adapt_batch_norms(model, None if variant == "rotta-trained" else checkpoint.norm_stats)
    if variant.startswith("rotta"):
        for layer in adaptation.layers:
            layer.trained_mean.copy_(layer.source_mean)
            layer.trained_var.copy_(layer.source_var)
    adaptation.set_adapting(not variant.endswith("frozen"))
    return model


def variant_mious(weights: str, views_count: int) -> dict[str, float]:
    """mIoU % of every variant over the first `views_count` follower views of the validation split."""
    checkpoint = load_checkpoint(weights)
    scenes = -(-views_count // 4)
    views = build_views("follower", "val", max(scenes, 24), cache_dir=".cache/views")
    return {variant: stream_miou(variant_model(checkpoint, variant), views, views_count, checkpoint.num_classes)
            for variant in VARIANTS}


def measure(options: Options) -> dict:
    torch.set_num_threads(options.threads)
    weights = options.follower_weights or str(DEFAULT_WEIGHTS["follower"])
    views = QUICK_VIEWS if options.quick else VIEWS
    return {"weights": weights, "views": views, "miou": variant_mious(weights, views)}


def markdown(result: dict) -> str:
    return markdown_table(["variant", "mIoU %"], [[variant, f"{miou:.2f}"] for variant, miou in result["miou"].items()])


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.bn_normalisation", description=__doc__.split("\n\n")[0])
    parser.add_argument("--views", type=int, default=VIEWS, help=f"follower views of the validation split (default {VIEWS})")
    parser.add_argument("--weights", default=str(DEFAULT_WEIGHTS["follower"]), help="DeepLabv3+ checkpoint")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(markdown({"miou": variant_mious(args.weights, args.views)}))


if __name__ == "__main__":
    main()
