"""SegFormer: parity with transformers, attention maps, stage grids, input sizes, bad input."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from skyseg_edge.models import create
from skyseg_edge.models.segformer import SEGFORMER_CONFIGS

transformers = pytest.importorskip("transformers")
safetensors_torch = pytest.importorskip("safetensors.torch")

torch.set_num_threads(2)
NUM_CLASSES = 23
#: The SkySeg paper's leader input, 600x400 (WxH); stage grids as the design states them.
PAPER_SIZE_HW = (400, 600)
PAPER_STAGE_HW = ((100, 150), (50, 75), (25, 38), (13, 19))
PARITY_ATOL = 1e-4


def hf_config(name: str, **overrides) -> "transformers.SegformerConfig":
    config = SEGFORMER_CONFIGS[name]
    return transformers.SegformerConfig(
        num_labels=NUM_CLASSES,
        hidden_sizes=list(config.hidden_sizes),
        depths=list(config.depths),
        decoder_hidden_size=config.decoder_hidden_size,
        **overrides,
    )


@pytest.fixture(scope="module")
def b1_pair(tmp_path_factory):
    """A random transformers SegFormer-B1 (eager attention) and ours loaded from its checkpoint file."""
    torch.manual_seed(0)
    hf = transformers.SegformerForSemanticSegmentation(hf_config("segformer-b1", attn_implementation="eager")).eval()
    # Non-trivial BN statistics, so the buffers are checked too.
    hf.decode_head.batch_norm.running_mean.normal_(0.0, 0.1)
    hf.decode_head.batch_norm.running_var.uniform_(0.5, 2.0)
    directory = tmp_path_factory.mktemp("hf_b1")
    hf.save_pretrained(directory)
    ours = create("segformer-b1", NUM_CLASSES)
    ours.load_state_dict(safetensors_torch.load_file(directory / "model.safetensors"), strict=True)
    return hf, ours


@pytest.mark.parametrize("size_hw", [PAPER_SIZE_HW, (512, 512)], ids=["600x400", "512x512"])
def test_transformers_checkpoint_gives_the_same_logits_and_attention_maps(b1_pair, size_hw):
    hf, ours = b1_pair
    pixel_values = torch.randn((1, 3, *size_hw), generator=torch.Generator().manual_seed(1))
    with torch.inference_mode():
        expected = hf(pixel_values, output_attentions=True)
        got = ours(pixel_values, output_attentions=True)
        fast = ours(pixel_values)
    quarter_hw = (math.ceil(size_hw[0] / 4), math.ceil(size_hw[1] / 4))
    assert got.logits.shape == expected.logits.shape == (1, NUM_CLASSES, *quarter_hw)
    assert (got.logits - expected.logits).abs().max() <= PARITY_ATOL
    assert (fast.logits - expected.logits).abs().max() <= PARITY_ATOL
    assert len(got.attentions) == len(expected.attentions) == sum(SEGFORMER_CONFIGS["segformer-b1"].depths)
    for ours_map, hf_map in zip(got.attentions, expected.attentions):
        assert ours_map.shape == hf_map.shape
        assert (ours_map - hf_map).abs().max() <= PARITY_ATOL
    if size_hw == PAPER_SIZE_HW:
        assert got.stage_hw == fast.stage_hw == PAPER_STAGE_HW


def test_state_dict_names_are_those_of_transformers_checkpoint_files(b1_pair, tmp_path):
    hf, ours = b1_pair
    hf.save_pretrained(tmp_path)
    file_names = set(safetensors_torch.load_file(tmp_path / "model.safetensors"))
    assert set(ours.state_dict()) == file_names
    assert "segformer.encoder.block.0.0.attention.self.query.weight" in file_names
    assert "decode_head.linear_c.3.proj.weight" in file_names


@pytest.mark.parametrize("name", list(SEGFORMER_CONFIGS))
def test_parameter_count_matches_transformers(name):
    hf = transformers.SegformerForSemanticSegmentation(hf_config(name))
    ours = create(name, NUM_CLASSES)
    assert sum(p.numel() for p in ours.parameters()) == sum(p.numel() for p in hf.parameters())


def test_segformer_b1_has_the_papers_parameter_count():
    assert sum(p.numel() for p in create("segformer-b1", NUM_CLASSES).parameters()) == 13_683_159


def test_attention_maps_are_probabilities_per_block_with_reduced_keys():
    model = create("segformer-b0", 5)
    config = SEGFORMER_CONFIGS["segformer-b0"]
    with torch.inference_mode():
        out = model(torch.randn(2, 3, 128, 96), output_attentions=True)
    stage_of_block = [stage for stage, depth in enumerate(config.depths) for _ in range(depth)]
    assert len(out.attentions) == len(stage_of_block)
    for probs, stage in zip(out.attentions, stage_of_block):
        (h, w), sr = out.stage_hw[stage], config.sr_ratios[stage]
        assert probs.shape == (2, config.num_attention_heads[stage], h * w, (h // sr) * (w // sr))
        torch.testing.assert_close(probs.sum(-1), torch.ones(probs.shape[:-1]))


def test_attentions_are_none_unless_asked():
    with torch.inference_mode():
        out = create("segformer-b0", 5)(torch.randn(1, 3, 64, 64))
    assert out.attentions is None
    assert len(out.stage_hw) == 4


def test_folded_decoder_equals_the_published_decoder():
    model = create("segformer-b0", 7)
    nn.init.normal_(model.decode_head.linear_fuse.weight, std=0.05)
    pixel_values = torch.randn(1, 3, 100, 140)
    with torch.inference_mode():
        folded = model(pixel_values).logits
        model.decode_head.fold_projections = False
        reference = model(pixel_values).logits
    torch.testing.assert_close(folded, reference, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("size_hw", [(400, 600), (300, 400), (333, 517), (32, 32)])
def test_any_input_size_gives_logits_at_a_quarter_rounded_up(size_hw):
    with torch.inference_mode():
        out = create("segformer-b0", 3)(torch.randn(1, 3, *size_hw))
    assert out.logits.shape == (1, 3, math.ceil(size_hw[0] / 4), math.ceil(size_hw[1] / 4))
    assert out.stage_hw[0] == out.logits.shape[2:]


def test_high_resolution_input_runs():
    with torch.inference_mode():
        out = create("segformer-b0", 3)(torch.randn(1, 3, 800, 1200))
    assert out.logits.shape == (1, 3, 200, 300)


def test_norm_layers_are_torch_types_the_adaptation_can_swap():
    model = create("segformer-b1", NUM_CLASSES)
    layer_norms = [m for m in model.modules() if isinstance(m, nn.LayerNorm)]
    assert len(layer_norms) == 30
    assert all(type(m) is nn.LayerNorm for m in layer_norms)
    assert [type(m) for m in model.modules() if isinstance(m, nn.BatchNorm2d)] == [nn.BatchNorm2d]


@pytest.mark.parametrize(
    ("pixel_values", "message"),
    [
        (torch.zeros(3, 64, 64), r"\(batch, 3, height, width\), got a 3-D tensor"),
        (torch.zeros(1, 4, 64, 64), "3 input channels"),
        (torch.zeros(1, 64, 64, 3), "3 input channels"),
        (torch.zeros(1, 3, 16, 64), "at least 32"),
    ],
    ids=["3d", "4-channels", "channels-last-image", "too-small"],
)
def test_bad_input_shape_is_a_clear_error(pixel_values, message):
    with pytest.raises(ValueError, match=message):
        create("segformer-b0", 3)(pixel_values)


def test_integer_input_is_a_clear_error():
    with pytest.raises(TypeError, match="floating-point"):
        create("segformer-b0", 3)(torch.zeros(1, 3, 64, 64, dtype=torch.uint8))
