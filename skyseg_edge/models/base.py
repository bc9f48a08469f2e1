"""What every segmentation model here returns, and the input checks they share."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn

#: Smallest input side accepted: SegFormer's first spatial reduction (kernel 8 on the 1/4 token
#: grid) needs a grid of at least 8, i.e. 29 input pixels; rounded up to one 32-pixel block.
MIN_INPUT_SIDE = 32


@dataclass(frozen=True)
class SegmentationOutput:
    """One forward pass.

    logits: (B, classes, ceil(H / 4), ceil(W / 4)), before softmax.
    attentions: SegFormer with `output_attentions=True` only, else None. One tensor per block in
        block order (stage 1 block 1, stage 1 block 2, stage 2 block 1, ...), each the softmax
        probabilities (B, heads, queries, keys) with queries = h_i * w_i of the block's stage grid
        (row-major) and keys its grid after spatial reduction.
    stage_hw: SegFormer: the (h, w) token grid of each of the 4 stages. DeepLab: ().
    """

    logits: Tensor
    attentions: tuple[Tensor, ...] | None = None
    stage_hw: tuple[tuple[int, int], ...] = ()


def check_pixel_values(pixel_values: Tensor, model_name: str) -> None:
    """Raise a clear error unless `pixel_values` is a float (B, 3, H, W) tensor with H, W >= 32."""
    if pixel_values.ndim != 4:
        raise ValueError(
            f"{model_name}: expected pixel_values of shape (batch, 3, height, width), "
            f"got a {pixel_values.ndim}-D tensor of shape {tuple(pixel_values.shape)}"
        )
    if pixel_values.shape[1] != 3:
        raise ValueError(
            f"{model_name}: expected 3 input channels (RGB) in dimension 1, got "
            f"{pixel_values.shape[1]} (shape {tuple(pixel_values.shape)}); "
            "images are (batch, 3, height, width), see models.image_to_tensor"
        )
    if not pixel_values.is_floating_point():
        raise TypeError(
            f"{model_name}: expected a floating-point tensor, got {pixel_values.dtype}; "
            "normalise images with models.image_to_tensor"
        )
    height, width = pixel_values.shape[2:]
    if min(height, width) < MIN_INPUT_SIDE:
        raise ValueError(
            f"{model_name}: input {height}x{width} (HxW) is too small, "
            f"both sides must be at least {MIN_INPUT_SIDE} pixels"
        )


#: Std of the final classifier's weights (mmsegmentation's decode heads): a fresh model then
#: starts with small logits, i.e. a near-uniform prediction and a loss near log(classes).
CLASSIFIER_INIT_STD = 0.01


def init_weights(model: nn.Module, classifier: nn.Conv2d) -> None:
    """Training-from-scratch initialisation shared by the models here.

    Linear: truncated normal, std 0.02 (SegFormer's reference code); conv: He normal over fan-out
    (SegFormer's and torchvision's MobileNetV2), except the final `classifier`: normal with
    CLASSIFIER_INIT_STD; norms: weight 1, bias 0; all biases 0.
    """
    for module in model.modules():
        if isinstance(module, nn.Linear):
            nn.init.trunc_normal_(module.weight, std=0.02)
        elif isinstance(module, nn.Conv2d):
            nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(module, (nn.LayerNorm, nn.BatchNorm2d)):
            nn.init.ones_(module.weight)
        if isinstance(module, (nn.Linear, nn.Conv2d, nn.LayerNorm, nn.BatchNorm2d)) and module.bias is not None:
            nn.init.zeros_(module.bias)
    nn.init.normal_(classifier.weight, std=CLASSIFIER_INIT_STD)
