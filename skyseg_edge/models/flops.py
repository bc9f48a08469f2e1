"""FLOPs of one forward pass at batch 1, as torch's flop counter counts them (2 per multiply-add)."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from skyseg_edge.models.segformer import SegFormer


@contextmanager
def reference_computation(model: nn.Module) -> Iterator[None]:
    """Eval mode and, for SegFormer, the published decoder order instead of the folded one."""
    was_training = model.training
    model.eval()
    folded = isinstance(model, SegFormer) and model.decode_head.fold_projections
    if folded:
        model.decode_head.fold_projections = False
    try:
        yield
    finally:
        if folded:
            model.decode_head.fold_projections = True
        model.train(was_training)


def count_flops(model: nn.Module, size_hw: tuple[int, int]) -> int:
    """Total FLOPs of the model's published computation on one (1, 3, H, W) input.

    SegFormer runs its eager attention path (the counter does not see the CPU sdpa kernel) and its
    reference decoder, so the figure is that of the architecture as published (B1 at 600x400:
    27.8 GFLOPs), whatever shortcuts the fast forward takes.
    """
    parameter = next(model.parameters())
    pixel_values = torch.zeros((1, 3, *size_hw), dtype=parameter.dtype, device=parameter.device)
    with torch.inference_mode(), reference_computation(model), FlopCounterMode(display=False) as counter:
        if isinstance(model, SegFormer):
            model(pixel_values, output_attentions=True)
        else:
            model(pixel_values)
    return int(counter.get_total_flops())
