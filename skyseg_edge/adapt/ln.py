"""LN adaptation on the leader (paper, section "Cross-device TTA", leader part).

Every LayerNorm of the leader's Transformer keeps an EMA (alpha 0.05) of the per-channel mean and
variance of its input over tokens, initialised from training data. Before the usual LayerNorm,
the input is re-standardised: mapped from the EMA statistics (where the test stream is now) to
the source statistics (where the model was trained),

    x' = (x - mu_ema) / sqrt(var_ema + eps) * sqrt(var_src + eps) + mu_src,

which is the identity while the EMA equals the source statistics.

Why per channel: the paper writes one scalar mean and variance over C x H x W, and two literal
readings of that formula exist; both are implemented, and `skyseg-edge eval --ln-forms` measures
all three (docs/evaluation.md).

- `scalar`: re-standardise with the scalar statistics, then the usual LayerNorm. A scalar affine
  change of a token, a * x + b, is cancelled exactly by LayerNorm (which subtracts the token's
  mean and divides by its standard deviation), so this form leaves the output unchanged; a test
  shows it.
- `scalar-norm`: the LayerNorm normalises with the EMA scalar mean and variance in place of each
  token's own, x_hat = (x - mu_ema) / sqrt(var_ema + eps), then its affine weight and bias. This
  is no longer the trained LayerNorm even while the EMA equals the source statistics.

The default is per channel (`channel`).
"""

from __future__ import annotations

from typing import Iterable, Mapping

import torch
from torch import nn
from torch.nn import functional as F

from skyseg_edge.adapt.source_stats import DEFAULT_ALPHA, record_source_statistics, token_channel_stats
from skyseg_edge.adapt.swap import replace_module
from skyseg_edge.config import DEFAULT_LN_FORM, LN_FORMS

#: Forms whose statistics are one scalar mean and variance over C x H x W per input.
SCALAR_LN_FORMS = ("scalar", "scalar-norm")


class AdaptiveLayerNorm(nn.LayerNorm):
    """A LayerNorm over the last dim whose input is re-standardised with EMA statistics.

    Same parameters and state-dict entries as the LayerNorm it replaces; the statistics are
    non-persistent buffers of shape (C,) (or (1,) in the scalar forms).
    """

    def __init__(self, layer_norm: nn.LayerNorm, source_mean: torch.Tensor, source_var: torch.Tensor,
                 alpha: float = DEFAULT_ALPHA, form: str = DEFAULT_LN_FORM):
        if form not in LN_FORMS:
            raise ValueError(f"unknown LN adaptation form {form!r}; valid: {', '.join(LN_FORMS)}")
        if len(layer_norm.normalized_shape) != 1:
            raise ValueError("LN adaptation supports LayerNorms over the last dimension only")
        super().__init__(layer_norm.normalized_shape, eps=layer_norm.eps,
                         elementwise_affine=layer_norm.elementwise_affine)
        if layer_norm.elementwise_affine:
            self.weight = layer_norm.weight
            self.bias = layer_norm.bias
        self.alpha = alpha
        self.form = form
        self.adapting = True
        source_mean = source_mean.detach().float().reshape(-1)
        source_var = source_var.detach().float().reshape(-1)
        self.register_buffer("source_mean", source_mean.clone(), persistent=False)
        self.register_buffer("source_var", source_var.clone(), persistent=False)
        self.register_buffer("running_mean", source_mean.clone(), persistent=False)
        self.register_buffer("running_var", source_var.clone(), persistent=False)

    def batch_statistics(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """This input's statistics: per channel over tokens (C,), or one scalar (1,)."""
        if self.form in SCALAR_LN_FORMS:
            var, mean = torch.var_mean(x.float(), unbiased=False)
            return mean.reshape(1), var.reshape(1)
        mean, var = token_channel_stats(x)
        return mean.mean(dim=0), var.mean(dim=0)

    def reset(self) -> None:
        """Back to the source statistics."""
        self.running_mean.copy_(self.source_mean)
        self.running_var.copy_(self.source_var)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.adapting:
            mean, var = self.batch_statistics(x)
            self.running_mean.mul_(1.0 - self.alpha).add_(mean, alpha=self.alpha)
            self.running_var.mul_(1.0 - self.alpha).add_(var, alpha=self.alpha)
            if self.form == "scalar-norm":
                x_hat = (x - self.running_mean.to(x.dtype)) * torch.rsqrt(self.running_var + self.eps).to(x.dtype)
                if self.weight is None:
                    return x_hat
                return x_hat * self.weight + self.bias
            scale = torch.sqrt((self.source_var + self.eps) / (self.running_var + self.eps))
            x = (x - self.running_mean.to(x.dtype)) * scale.to(x.dtype) + self.source_mean.to(x.dtype)
        return F.layer_norm(x, self.normalized_shape, self.weight, self.bias, self.eps)


class LnAdaptation:
    """The leader model's adaptive LayerNorms, switched and reset together."""

    def __init__(self, layers: Mapping[str, AdaptiveLayerNorm]):
        self.layers = dict(layers)

    def set_adapting(self, adapting: bool) -> None:
        for layer in self.layers.values():
            layer.adapting = adapting

    def reset(self) -> None:
        for layer in self.layers.values():
            layer.reset()


def adapt_layer_norms(model: nn.Module, source_stats: Mapping[str, torch.Tensor] | None,
                      alpha: float = DEFAULT_ALPHA, form: str = DEFAULT_LN_FORM) -> LnAdaptation:
    """Swap every nn.LayerNorm of `model` for an AdaptiveLayerNorm, in place.

    source_stats: "<name>.mean" / "<name>.var" per LayerNorm (see `record_ln_statistics`); the
    scalar forms reduce them to one mean and variance. Without source statistics adaptation is
    impossible and this raises, naming the first layer that lacks them.
    """
    layers: dict[str, AdaptiveLayerNorm] = {}
    for name, module in list(model.named_modules()):
        if type(module) is not nn.LayerNorm:
            continue
        key_mean, key_var = f"{name}.mean", f"{name}.var"
        if source_stats is None or key_mean not in source_stats or key_var not in source_stats:
            raise ValueError(f"no source statistics for LayerNorm {name!r}: record them on training data first")
        mean, var = source_stats[key_mean], source_stats[key_var]
        if form in SCALAR_LN_FORMS:
            # The scalar statistics of the pooled per-channel ones: E[x] and E[x^2] - E[x]^2.
            scalar_mean = mean.mean()
            var = ((var + mean.square()).mean() - scalar_mean.square()).reshape(1)
            mean = scalar_mean.reshape(1)
        layer = AdaptiveLayerNorm(module, mean, var, alpha=alpha, form=form)
        replace_module(model, name, layer)
        layers[name] = layer
    return LnAdaptation(layers)


def record_ln_statistics(model: nn.Module, batches: Iterable[torch.Tensor]) -> dict[str, torch.Tensor]:
    """Per-channel source statistics of every LayerNorm input, averaged per image."""
    return record_source_statistics(model, nn.LayerNorm, token_channel_stats, batches)
