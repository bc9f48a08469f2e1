"""The factory, preprocessing, BN layout of any model and FLOPs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from skyseg_edge.models import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    MODEL_NAMES,
    bn_layout,
    count_flops,
    create,
    family,
    image_to_tensor,
)

torch.set_num_threads(2)
#: Reference FLOPs at 600x400 (2 per multiply-add), from the design (reference implementations).
REFERENCE_GFLOPS_600X400 = {"segformer-b1": 27.8, "deeplabv3plus-mobilenetv2": 48.6}
FLOPS_TOLERANCE = 0.01


def test_model_names_are_the_papers_four():
    assert MODEL_NAMES == ("segformer-b0", "segformer-b1", "segformer-b2", "deeplabv3plus-mobilenetv2")


def test_unknown_name_is_an_error_listing_the_valid_ones():
    with pytest.raises(ValueError, match="segformer-b0, segformer-b1, segformer-b2, deeplabv3plus-mobilenetv2"):
        create("segformer-b9", 3)
    with pytest.raises(ValueError, match="valid models"):
        family("unet")


@pytest.mark.parametrize("num_classes", [0, -1, 2.5, True])
def test_class_count_must_be_a_positive_integer(num_classes):
    with pytest.raises(ValueError, match="num_classes"):
        create("segformer-b0", num_classes)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_created_model_carries_its_name_and_class_count_in_eval_mode(name):
    model = create(name, 7)
    assert (model.name, model.num_classes, model.training) == (name, 7, False)
    assert family(name) == ("deeplab" if name.startswith("deeplab") else "segformer")


@pytest.mark.parametrize("name", ["segformer-b1", "deeplabv3plus-mobilenetv2"])
def test_flops_at_600x400_match_the_reference(name):
    gflops = count_flops(create(name, 23), (400, 600)) / 1e9
    assert gflops == pytest.approx(REFERENCE_GFLOPS_600X400[name], rel=FLOPS_TOLERANCE)


def test_flops_count_leaves_the_model_as_it_was():
    model = create("segformer-b0", 3).train()
    count_flops(model, (64, 64))
    assert model.training and model.decode_head.fold_projections


def test_flops_grow_with_the_input_area():
    model = create("deeplabv3plus-mobilenetv2", 23)
    assert count_flops(model, (256, 256)) * 4 == pytest.approx(count_flops(model, (512, 512)), rel=0.02)


def test_bn_layout_works_for_any_model():
    segformer = bn_layout(create("segformer-b1", 23))
    assert segformer.names == ("decode_head.batch_norm",) and segformer.total_channels == 256
    plain = bn_layout(nn.Sequential(nn.Conv2d(3, 8, 3), nn.BatchNorm2d(8), nn.ReLU(), nn.BatchNorm2d(8)))
    assert plain.names == ("1", "3") and plain.channels == (8, 8) and plain.total_channels == 16


def test_image_to_tensor_normalises_with_imagenet_statistics():
    image = np.zeros((4, 6, 3), dtype=np.uint8)
    image[..., 0], image[..., 1], image[..., 2] = 255, 128, 0
    tensor = image_to_tensor(image)
    assert tensor.shape == (1, 3, 4, 6) and tensor.dtype == torch.float32 and tensor.is_contiguous()
    expected = [(value / 255.0 - mean) / std for value, mean, std in zip((255, 128, 0), IMAGENET_MEAN, IMAGENET_STD)]
    torch.testing.assert_close(tensor[0, :, 0, 0], torch.tensor(expected))


def test_image_to_tensor_accepts_a_batch_in_order():
    batch = np.random.default_rng(0).integers(0, 256, size=(2, 5, 7, 3), dtype=np.uint8)
    tensor = image_to_tensor(batch)
    assert tensor.shape == (2, 3, 5, 7)
    torch.testing.assert_close(tensor[1:], image_to_tensor(batch[1]))


@pytest.mark.parametrize(
    ("image", "error"),
    [
        (np.zeros((4, 6, 3), dtype=np.float32), TypeError),
        (np.zeros((4, 6), dtype=np.uint8), ValueError),
        (np.zeros((3, 4, 6), dtype=np.uint8), ValueError),
    ],
    ids=["float", "grey", "channels-first"],
)
def test_image_to_tensor_rejects_what_is_not_uint8_rgb(image, error):
    with pytest.raises(error):
        image_to_tensor(image)
