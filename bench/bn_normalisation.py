"""What a follower's robust BN layers normalise with, measured on clean validation views.

    python -m bench.bn_normalisation [--views 48] [--weights PATH]

The shipped DeepLabv3+ (or --weights) over the first --views follower views of the synthetic
validation split, as one stream (adaptation carries over from view to view, no peers), mIoU %:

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

from skyseg_edge.adapt import adapt_batch_norms
from skyseg_edge.metrics import ConfusionAccumulator
from skyseg_edge.models import DEFAULT_WEIGHTS, image_to_tensor, load_checkpoint
from skyseg_edge.training.views import build_views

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


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.bn_normalisation", description=__doc__.split("\n\n")[0])
    parser.add_argument("--views", type=int, default=48, help="follower views of the validation split (default 48)")
    parser.add_argument("--weights", default=str(DEFAULT_WEIGHTS["follower"]), help="DeepLabv3+ checkpoint")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    checkpoint = load_checkpoint(args.weights)
    scenes = -(-args.views // 4)
    views = build_views("follower", "val", max(scenes, 24), cache_dir=".cache/views")
    print("| variant | mIoU % |\n| --- | ---: |")
    for variant in VARIANTS:
        miou = stream_miou(variant_model(checkpoint, variant), views, args.views, checkpoint.num_classes)
        print(f"| {variant} | {miou:.2f} |")


if __name__ == "__main__":
    main()
