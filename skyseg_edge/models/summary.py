"""One model's sizes, layouts, FLOPs, output shapes and CPU latency: a row of `skyseg-edge models`."""

from __future__ import annotations

import os
import statistics
import tempfile
import time

import torch
from torch import nn

from skyseg_edge.models.bn import bn_layout
from skyseg_edge.models.checkpoint import save_checkpoint
from skyseg_edge.models.factory import create, family
from skyseg_edge.models.flops import count_flops


def describe(name: str, size_hw: tuple[int, int], num_classes: int, runs: int) -> dict:
    """The row of one model: sizes, layouts, FLOPs, shapes and median batch-1 latency."""
    model = create(name, num_classes)
    with tempfile.TemporaryDirectory() as directory:
        path = os.path.join(directory, "model.pt")
        save_checkpoint(path, model, class_names=[f"class_{i}" for i in range(num_classes)])
        fp16_bytes = os.path.getsize(path)
    layout = bn_layout(model)
    pixel_values = torch.zeros((1, 3, *size_hw))
    latencies_ms = []
    with torch.inference_mode():
        output = model(pixel_values)
        for _ in range(runs):
            start = time.perf_counter()
            model(pixel_values)
            latencies_ms.append((time.perf_counter() - start) * 1000.0)
    return {
        "name": name,
        "params": sum(parameter.numel() for parameter in model.parameters()),
        "fp16_bytes": fp16_bytes,
        "bn_layers": len(layout.names),
        "bn_channels": layout.total_channels,
        "ln_layers": sum(isinstance(module, nn.LayerNorm) for module in model.modules()),
        "gflops": round(count_flops(model, size_hw) / 1e9, 3),
        "output_shape": list(output.logits.shape),
        "stage_grids": [list(hw) for hw in output.stage_hw] if family(name) == "segformer" else None,
        "latency_ms": round(statistics.median(latencies_ms), 1),
    }
