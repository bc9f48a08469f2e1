"""Adaptation statistics checked against values computed independently of the layers: the input
each layer saw (a forward pre-hook) in float64 numpy, the update rules as docs/algorithms.md
writes them. Expected values never come from the layers' own fields, so a layer that computed
the unbiased variance, a mean off by 10% or a shift amplified instead of removed fails here."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn
from torch.nn import functional as F

from skyseg_edge.adapt import AdaptiveLayerNorm, BnStatistics, RobustBatchNorm2d, adapt_batch_norms
from skyseg_edge.adapt.source_stats import DEFAULT_ALPHA
from skyseg_edge.models import bn_layout


class TwoBnModel(nn.Module):
    """conv -> BN -> ReLU -> conv -> BN: small, with spatial maps of 5x4 = 20 values per channel
    (so the unbiased variance is 5% off the biased one)."""

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 6, 3, padding=1)
        self.bn1 = nn.BatchNorm2d(6)
        self.conv2 = nn.Conv2d(6, 4, 3, padding=1)
        self.bn2 = nn.BatchNorm2d(4)

    def forward(self, x):
        return self.bn2(self.conv2(torch.relu(self.bn1(self.conv1(x)))))


def _trained_model() -> TwoBnModel:
    torch.manual_seed(0)
    model = TwoBnModel().eval()
    for bn in (model.bn1, model.bn2):  # trained statistics unlike the per-image ones
        bn.running_mean.uniform_(-0.5, 0.5)
        bn.running_var.uniform_(0.5, 2.0)
        bn.weight.data.uniform_(0.5, 1.5)
        bn.bias.data.uniform_(-0.2, 0.2)
    return model


def _source_statistics(model: TwoBnModel) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(5)
    return {f"{name}.{kind}": (torch.rand(bn.num_features, generator=generator) * (2.0 if kind == "var" else 1.0)
                               + (0.5 if kind == "var" else -0.5))
            for name, bn in (("bn1", model.bn1), ("bn2", model.bn2)) for kind in ("mean", "var")}


def _inputs_seen(layers: list[nn.Module]) -> tuple[list[np.ndarray], list]:
    """A list that receives, per forward, each layer's input as float64 numpy; and the hooks."""
    seen: list[np.ndarray] = []
    handles = [layer.register_forward_pre_hook(lambda _m, args: seen.append(args[0].detach().double().numpy()))
               for layer in layers]
    return seen, handles


def _biased(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and biased variance over N x H x W of an (N, C, H, W) input."""
    return x.mean(axis=(0, 2, 3)), x.var(axis=(0, 2, 3))


@pytest.fixture
def adapted():
    model = _trained_model()
    trained = {name: (bn.running_mean.double().numpy().copy(), bn.running_var.double().numpy().copy(),
                      bn.weight.detach().double().numpy().copy(), bn.bias.detach().double().numpy().copy())
               for name, bn in (("bn1", model.bn1), ("bn2", model.bn2))}
    source = _source_statistics(model)
    adaptation = adapt_batch_norms(model, source)
    layers = [model.bn1, model.bn2]
    assert all(isinstance(layer, RobustBatchNorm2d) for layer in layers)
    return model, adaptation, layers, trained, {k: v.double().numpy() for k, v in source.items()}


def _image(seed: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(1, 3, 5, 4, generator=generator) * 1.7 + 0.3


def test_local_statistics_are_the_biased_statistics_of_the_layers_input(adapted):
    model, adaptation, layers, _, _ = adapted
    seen, _ = _inputs_seen(layers)
    with torch.no_grad():
        model(_image(1))
    expected_means = np.concatenate([_biased(x)[0] for x in seen])
    expected_vars = np.concatenate([_biased(x)[1] for x in seen])
    local = adaptation.local_statistics()
    np.testing.assert_allclose(local.means.astype(np.float64), expected_means, rtol=2e-3, atol=2e-3)
    np.testing.assert_allclose(local.variances.astype(np.float64), expected_vars, rtol=2e-3, atol=1e-3)
    # The fp16 payload is too coarse to tell the unbiased variance (x 20/19) by itself: check the
    # layers' fp32 values too.
    for layer, x in zip(layers, seen):
        mean, var = _biased(x)
        np.testing.assert_allclose(layer.local_mean.double().numpy(), mean, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(layer.local_var.double().numpy(), var, rtol=1e-5, atol=1e-6)


def test_running_statistics_follow_the_ema_of_local_and_peer_statistics(adapted):
    model, adaptation, layers, _, source = adapted
    layout = bn_layout(model)
    generator = np.random.default_rng(9)
    peer = BnStatistics(means=generator.normal(0, 1, layout.total_channels).astype(np.float16),
                        variances=generator.uniform(0.2, 3.0, layout.total_channels).astype(np.float16),
                        fingerprint=layout.fingerprint)
    seen, _ = _inputs_seen(layers)
    with torch.no_grad():
        model(_image(2))  # no peers yet
        first = [_biased(x) for x in seen]
        adaptation.use_peer_statistics([peer])
        seen.clear()
        model(_image(3))  # local and one peer
        second = [_biased(x) for x in seen]
    a = DEFAULT_ALPHA
    splits = np.cumsum(layout.channels)[:-1]
    peer_means = np.split(peer.means.astype(np.float64), splits)
    peer_vars = np.split(peer.variances.astype(np.float64), splits)
    for i, (name, layer) in enumerate(zip(("bn1", "bn2"), layers)):
        mean_1 = (1 - a) * source[f"{name}.mean"] + a * first[i][0]
        var_1 = (1 - a) * source[f"{name}.var"] + a * first[i][1]
        mean_2 = (1 - a) * mean_1 + a * (second[i][0] + peer_means[i]) / 2
        var_2 = (1 - a) * var_1 + a * (second[i][1] + peer_vars[i]) / 2
        np.testing.assert_allclose(layer.running_mean.double().numpy(), mean_2, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(layer.running_var.double().numpy(), var_2, rtol=1e-5, atol=1e-6)


def test_the_output_is_normalised_with_the_trained_statistics_moved_as_the_running_ones_moved(adapted):
    model, _, layers, trained, source = adapted
    seen, _ = _inputs_seen(layers)
    outputs: list[np.ndarray] = []
    for layer in layers:
        layer.register_forward_hook(lambda _m, _args, out: outputs.append(out.detach().double().numpy()))
    with torch.no_grad():
        model(_image(4))
    a, eps = DEFAULT_ALPHA, layers[0].eps
    for name, x, out in zip(("bn1", "bn2"), seen, outputs):
        trained_mean, trained_var, weight, bias = trained[name]
        mean, var = _biased(x)
        running_mean = (1 - a) * source[f"{name}.mean"] + a * mean
        running_var = (1 - a) * source[f"{name}.var"] + a * var
        norm_mean = trained_mean + (running_mean - source[f"{name}.mean"])
        norm_var = (trained_var + eps) * (running_var + eps) / (source[f"{name}.var"] + eps) - eps
        expected = ((x - norm_mean[None, :, None, None]) / np.sqrt(norm_var[None, :, None, None] + eps)
                    * weight[None, :, None, None] + bias[None, :, None, None])
        np.testing.assert_allclose(out, expected, rtol=1e-4, atol=1e-4)


# -- LN adaptation ---------------------------------------------------------------------------


def _tokens(seed: int, count: int = 64, channels: int = 8) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(1, count, channels, generator=generator)


def test_ln_adaptation_removes_a_per_channel_shift_instead_of_amplifying_it():
    """Source statistics from clean tokens; a stream shifted per channel (scale and offset). After
    the EMA has followed the stream, the adapted LayerNorm of a shifted input is close to the
    plain LayerNorm of the clean one, far closer than without adaptation."""
    channels = 8
    torch.manual_seed(0)
    norm = nn.LayerNorm(channels)
    norm.weight.data.uniform_(0.5, 1.5)
    norm.bias.data.uniform_(-0.3, 0.3)
    clean = [_tokens(seed) for seed in range(20)]
    source_mean = torch.stack([t[0].mean(dim=0) for t in clean]).mean(dim=0)
    source_var = torch.stack([t[0].var(dim=0, unbiased=False) for t in clean]).mean(dim=0)
    scale = torch.linspace(0.4, 2.5, channels)
    offset = torch.linspace(-2.0, 3.0, channels)
    adapted = AdaptiveLayerNorm(norm, source_mean, source_var, alpha=DEFAULT_ALPHA)
    with torch.no_grad():
        for seed in range(100, 300):  # the EMA follows the shifted stream
            adapted(_tokens(seed) * scale + offset)
        test = _tokens(999)
        reference = F.layer_norm(test, (channels,), norm.weight, norm.bias, norm.eps)
        shifted = test * scale + offset
        with_adaptation = adapted(shifted)
        without = F.layer_norm(shifted, (channels,), norm.weight, norm.bias, norm.eps)
    error_adapted = (with_adaptation - reference).abs().mean().item()
    error_plain = (without - reference).abs().mean().item()
    assert error_adapted < 0.25 * error_plain, (error_adapted, error_plain)
    assert error_adapted < 0.15, error_adapted


def test_ln_adaptation_ema_is_of_the_biased_per_channel_statistics_of_each_input():
    channels = 8
    norm = nn.LayerNorm(channels)
    source_mean, source_var = torch.zeros(channels), torch.ones(channels)
    adapted = AdaptiveLayerNorm(norm, source_mean, source_var, alpha=0.5)
    x = _tokens(3, count=10) * 2.0 + 1.0
    with torch.no_grad():
        adapted(x)
    tokens = x[0].double().numpy()
    np.testing.assert_allclose(adapted.running_mean.double().numpy(), 0.5 * 0 + 0.5 * tokens.mean(axis=0),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(adapted.running_var.double().numpy(), 0.5 * 1 + 0.5 * tokens.var(axis=0),
                               rtol=1e-5, atol=1e-6)
