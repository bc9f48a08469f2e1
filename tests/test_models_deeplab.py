"""DeepLabv3+ / MobileNetV2: the paper's counts, BN layout, output grid, image pooling at batch 1."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from skyseg_edge.models import IMAGE_POOLING_BN, bn_layout, create

torch.set_num_threads(2)
NAME = "deeplabv3plus-mobilenetv2"
NUM_CLASSES = 23
#: SkySeg paper, Sec. VI (BN-stat volume) and the design's model table.
PAPER_BN_LAYERS = 60
PAPER_BN_CHANNELS = 17_872
PAPER_PARAMETERS = 5_816_567


@pytest.fixture(scope="module")
def model():
    return create(NAME, NUM_CLASSES)


def test_counts_match_the_paper(model):
    layout = bn_layout(model)
    assert len(layout.names) == PAPER_BN_LAYERS
    assert layout.total_channels == sum(layout.channels) == PAPER_BN_CHANNELS
    assert sum(p.numel() for p in model.parameters()) == PAPER_PARAMETERS


def test_bn_layout_is_in_registration_order_with_channel_counts(model):
    layout = bn_layout(model)
    expected = [(name, m.num_features) for name, m in model.named_modules() if isinstance(m, nn.BatchNorm2d)]
    assert list(zip(layout.names, layout.channels)) == expected
    assert layout.names[0] == "backbone.features.0.1"
    assert layout.names[-1] == "decoder.fuse.1.bn"
    assert IMAGE_POOLING_BN in layout.names


def test_bn_fingerprint_is_stable_and_tells_layouts_apart(model):
    again = bn_layout(create(NAME, 5))
    assert bn_layout(model).fingerprint == again.fingerprint  # the class count does not touch any BN
    assert bn_layout(model).fingerprint != bn_layout(create("segformer-b0", NUM_CLASSES)).fingerprint
    assert len(again.fingerprint) == 16 and int(again.fingerprint, 16) >= 0


def test_logits_are_the_stride_4_decoder_output_at_600x400(model):
    with torch.inference_mode():
        out = model(torch.randn(1, 3, 400, 600))
    assert out.logits.shape == (1, NUM_CLASSES, 100, 150)
    assert out.logits.is_contiguous()
    assert out.attentions is None and out.stage_hw == ()


def test_backbone_has_output_stride_16_and_low_level_stride_4(model):
    with torch.inference_mode():
        low_level, high_level = model.backbone(torch.randn(1, 3, 400, 600))
    assert low_level.shape == (1, 24, 100, 150)
    assert high_level.shape == (1, 320, 25, 38)


@pytest.mark.parametrize("size_hw", [(300, 400), (333, 517), (32, 32)])
def test_any_input_size_gives_logits_at_a_quarter_rounded_up(model, size_hw):
    with torch.inference_mode():
        out = model(torch.randn(1, 3, *size_hw))
    assert out.logits.shape == (1, NUM_CLASSES, math.ceil(size_hw[0] / 4), math.ceil(size_hw[1] / 4))


def test_batch_1_runs_with_every_bn_but_the_image_pooling_one_on_batch_statistics():
    model = create(NAME, 4)
    for name, module in model.named_modules():
        if isinstance(module, nn.BatchNorm2d):
            module.train(name != IMAGE_POOLING_BN)
    with torch.no_grad():
        out = model(torch.randn(1, 3, 64, 96))
    assert torch.isfinite(out.logits).all()


def test_image_pooling_bn_sees_a_1x1_map(model):
    seen = []
    bn = model.get_submodule(IMAGE_POOLING_BN)
    handle = bn.register_forward_hook(lambda module, inputs, output: seen.append(inputs[0].shape))
    try:
        with torch.inference_mode():
            model(torch.randn(1, 3, 64, 64))
    finally:
        handle.remove()
    assert seen == [torch.Size([1, 256, 1, 1])]


def test_norm_layers_are_torch_batchnorm(model):
    assert all(type(m) is nn.BatchNorm2d for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm))
    assert not any(isinstance(m, nn.LayerNorm) for m in model.modules())


@pytest.mark.parametrize(
    ("pixel_values", "error", "message"),
    [
        (torch.zeros(3, 64, 64), ValueError, "got a 3-D tensor"),
        (torch.zeros(1, 1, 64, 64), ValueError, "3 input channels"),
        (torch.zeros(1, 3, 64, 64, dtype=torch.int64), TypeError, "floating-point"),
    ],
    ids=["3d", "1-channel", "integer"],
)
def test_bad_input_is_a_clear_error(model, pixel_values, error, message):
    with pytest.raises(error, match=message):
        model(pixel_values)
