import pytest
import torch
from torch import nn

from skyseg_edge.adapt import AdaptiveLayerNorm, adapt_layer_norms, record_ln_statistics


class TokenModel(nn.Module):
    """(B, 3, H, W) -> tokens (B, H*W, 16) -> LayerNorm -> (B, 4, H, W): a stand-in block."""

    def __init__(self):
        super().__init__()
        self.embed = nn.Linear(3, 16)
        self.norm = nn.LayerNorm(16)
        self.head = nn.Linear(16, 4)

    def forward(self, x):
        b, _, h, w = x.shape
        tokens = self.embed(x.flatten(2).transpose(1, 2))
        out = self.head(self.norm(tokens))
        return out.transpose(1, 2).reshape(b, 4, h, w)


def source_batches(count=8, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return [torch.randn(1, 3, 6, 6, generator=generator) for _ in range(count)]


def shifted_input(seed=1):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(1, 3, 6, 6, generator=generator)
    return x * torch.tensor([2.0, 0.5, 1.5]).view(1, 3, 1, 1) + torch.tensor([1.0, -2.0, 0.5]).view(1, 3, 1, 1)


def model_and_stats():
    torch.manual_seed(0)
    model = TokenModel().eval()
    return model, record_ln_statistics(model, source_batches())


def test_recorded_statistics_are_per_image_channel_averages():
    model, stats = model_and_stats()
    tokens = [model.embed(b.flatten(2).transpose(1, 2)) for b in source_batches()]
    expected_mean = torch.stack([t[0].mean(dim=0) for t in tokens]).mean(dim=0)
    expected_var = torch.stack([t[0].var(dim=0, unbiased=False) for t in tokens]).mean(dim=0)
    assert torch.allclose(stats["norm.mean"], expected_mean, atol=1e-5)
    assert torch.allclose(stats["norm.var"], expected_var, atol=1e-5)


def test_paper_scalar_form_leaves_the_output_unchanged():
    model, stats = model_and_stats()
    x = shifted_input()
    with torch.no_grad():
        reference = model(x)
        adapt_layer_norms(model, stats, alpha=1.0, form="scalar")
        adapted = model(x)
    assert isinstance(model.norm, AdaptiveLayerNorm)
    assert torch.allclose(adapted, reference, atol=1e-4)


def test_per_channel_form_changes_the_output():
    model, stats = model_and_stats()
    x = shifted_input()
    with torch.no_grad():
        reference = model(x)
        adapt_layer_norms(model, stats, alpha=1.0, form="channel")
        adapted = model(x)
    assert (adapted - reference).abs().max() > 1e-2


def test_adaptation_is_the_identity_while_statistics_equal_the_source():
    model, stats = model_and_stats()
    x = shifted_input()
    with torch.no_grad():
        reference = model(x)
        ln = adapt_layer_norms(model, stats)
        ln.set_adapting(False)
        assert torch.allclose(model(x), reference, atol=1e-6)
        model.norm.alpha = 0.0
        ln.set_adapting(True)
        assert torch.allclose(model(x), reference, atol=1e-4)


def test_ema_matches_a_hand_computation():
    model, stats = model_and_stats()
    adapt_layer_norms(model, stats, alpha=0.05)
    frames = [shifted_input(seed) for seed in (3, 4)]
    expected_mean, expected_var = stats["norm.mean"].clone(), stats["norm.var"].clone()
    with torch.no_grad():
        for x in frames:
            tokens = model.embed(x.flatten(2).transpose(1, 2))[0]
            expected_mean = 0.95 * expected_mean + 0.05 * tokens.mean(dim=0)
            expected_var = 0.95 * expected_var + 0.05 * tokens.var(dim=0, unbiased=False)
            model(x)
    assert torch.allclose(model.norm.running_mean, expected_mean, atol=1e-5)
    assert torch.allclose(model.norm.running_var, expected_var, atol=1e-5)


def test_reset_returns_to_the_source_statistics_and_state_dict_is_unchanged():
    model, stats = model_and_stats()
    keys_before = set(model.state_dict())
    ln = adapt_layer_norms(model, stats)
    with torch.no_grad():
        model(shifted_input())
    assert not torch.allclose(model.norm.running_mean, stats["norm.mean"])
    ln.reset()
    assert torch.allclose(model.norm.running_mean, stats["norm.mean"])
    assert torch.allclose(model.norm.running_var, stats["norm.var"])
    assert set(model.state_dict()) == keys_before


def test_missing_source_statistics_name_the_layer():
    model, _ = model_and_stats()
    with pytest.raises(ValueError, match="'norm'"):
        adapt_layer_norms(model, {})


def test_the_input_is_restandardised_from_the_ema_to_the_source_statistics_with_alpha_0_05():
    model, stats = model_and_stats()
    adapt_layer_norms(model, stats)  # the default alpha
    layer = model.norm
    with torch.no_grad():
        tokens = model.embed(shifted_input().flatten(2).transpose(1, 2))
        mu_src, var_src = stats["norm.mean"], stats["norm.var"]
        mu_ema = 0.95 * mu_src + 0.05 * tokens[0].mean(dim=0)
        var_ema = 0.95 * var_src + 0.05 * tokens[0].var(dim=0, unbiased=False)
        restandardised = (tokens - mu_ema) / torch.sqrt(var_ema + layer.eps) * torch.sqrt(var_src + layer.eps) + mu_src
        expected = torch.nn.functional.layer_norm(restandardised, (16,), layer.weight, layer.bias, layer.eps)
        assert torch.allclose(layer(tokens), expected, atol=1e-5)


def test_the_scalar_norm_reading_normalises_every_token_with_the_running_scalar_statistics():
    """The paper's formula read literally as the LayerNorm's own statistics: one EMA mean and
    variance over C x H x W (from the source ones, alpha 0.05) in place of each token's, then the
    affine weight and bias; computed here in float64 from the layer's input."""
    model, stats = model_and_stats()
    adapt_layer_norms(model, stats, form="scalar-norm")
    layer = model.norm
    with torch.no_grad():
        tokens = model.embed(shifted_input().flatten(2).transpose(1, 2)).double()
        mean_c, var_c = stats["norm.mean"].double(), stats["norm.var"].double()
        mu_src = mean_c.mean()
        var_src = (var_c + mean_c**2).mean() - mu_src**2  # the pooled per-channel statistics
        mu_ema = 0.95 * mu_src + 0.05 * tokens.mean()
        var_ema = 0.95 * var_src + 0.05 * ((tokens - tokens.mean()) ** 2).mean()
        expected = (tokens - mu_ema) / torch.sqrt(var_ema + layer.eps) * layer.weight.double() + layer.bias.double()
        adapted = layer(tokens.float())
        assert torch.allclose(adapted.double(), expected, atol=1e-5)
        per_token = torch.nn.functional.layer_norm(tokens.float(), (16,), layer.weight, layer.bias, layer.eps)
        assert (adapted - per_token).abs().max() > 0.1, "not the trained LayerNorm's per-token normalisation"


def test_an_unknown_reading_is_named_with_the_valid_ones():
    model, stats = model_and_stats()
    with pytest.raises(ValueError, match="valid: channel, scalar, scalar-norm"):
        adapt_layer_norms(model, stats, form="token")
