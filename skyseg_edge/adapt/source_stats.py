"""Source statistics: what adaptation starts from, recorded on training data.

For every norm layer of one type, the per-channel mean and (biased) variance of its input are
computed per image, exactly as adaptation computes them at test time with batch size 1, and
averaged over the images. Keeping the per-image form (rather than pooling all pixels of all
images) matters: the EMA at test time averages per-image statistics, so starting it from pooled
statistics would drift even on clean data.

The statistics are stored in a checkpoint's `norm_stats` as `"<module name>.mean"` and
`"<module name>.var"` fp32 tensors of shape (C,).
"""

from __future__ import annotations

from typing import Callable, Iterable

import torch
from torch import nn

#: EMA momentum of both adaptations (paper, section "Implementation", after RoTTA).
DEFAULT_ALPHA = 0.05

#: Reduces a norm layer's input to per-image, per-channel (mean, var), each (images, C), or None
#: where the input has no statistics to take (a 1x1 map).
ChannelStats = Callable[[torch.Tensor], "tuple[torch.Tensor, torch.Tensor] | None"]


def token_channel_stats(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """LayerNorm input (B, N, C) -> per-image mean and variance over tokens, each (B, C)."""
    var, mean = torch.var_mean(x.float(), dim=tuple(range(1, x.dim() - 1)), unbiased=False)
    return mean, var


def spatial_channel_stats(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
    """BatchNorm input (B, C, H, W) -> per-image mean and variance over H x W, each (B, C);
    None for a 1x1 map (the ASPP image-pooling branch), which has no spatial statistics."""
    if x.shape[2] * x.shape[3] == 1:
        return None
    var, mean = torch.var_mean(x.float(), dim=(2, 3), unbiased=False)
    return mean, var


def record_source_statistics(
    model: nn.Module,
    layer_type: type[nn.Module],
    channel_stats: ChannelStats,
    batches: Iterable[torch.Tensor],
) -> dict[str, torch.Tensor]:
    """Average per-image input statistics of every `layer_type` module over `batches`.

    batches: model inputs (B, 3, H, W); the model runs in eval mode without gradients.
    Returns {"<name>.mean": (C,), "<name>.var": (C,)} in fp32, for the layers that had statistics.
    """
    sums: dict[str, list[torch.Tensor]] = {}
    images = 0

    def hook_for(name: str):
        def hook(_module, inputs):
            stats = channel_stats(inputs[0])
            if stats is None:
                return
            mean, var = stats
            total = sums.setdefault(name, [torch.zeros(mean.shape[1]), torch.zeros(mean.shape[1])])
            total[0] += mean.sum(dim=0)
            total[1] += var.sum(dim=0)

        return hook

    handles = [
        module.register_forward_pre_hook(hook_for(name))
        for name, module in model.named_modules()
        if isinstance(module, layer_type)
    ]
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            for batch in batches:
                model(batch)
                images += batch.shape[0]
    finally:
        for handle in handles:
            handle.remove()
        model.train(was_training)
    if images == 0:
        raise ValueError("no images to record source statistics from")
    stats: dict[str, torch.Tensor] = {}
    for name, (mean_sum, var_sum) in sums.items():
        stats[f"{name}.mean"] = mean_sum / images
        stats[f"{name}.var"] = var_sum / images
    return stats
