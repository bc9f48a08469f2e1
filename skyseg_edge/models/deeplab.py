"""DeepLabv3+ (Chen et al., ECCV 2018) with a MobileNetV2 backbone (Sandler et al., CVPR 2018).

Contract
- input: pixel_values (B, 3, H, W) float32, normalised by `image_to_tensor`; any H, W >= 32.
- backbone: MobileNetV2 `features[0:18]`, without the final 1x1 conv to 1280 channels, at output
  stride 16: the 160-channel group keeps stride 1 and its later blocks (and the 320-channel
  block) use dilation 2. Low-level features: `features[3]` (24 channels, stride 4, grid
  ceil((H, W) / 4)); high-level: `features[17]` (320 channels, stride 16).
- ASPP (256 channels each): a 1x1 conv, three 3x3 convs at rates 6, 12, 18, and image pooling
  (global mean, 1x1 conv, BN, ReLU, broadcast back); concatenated and projected by a 1x1 conv.
- decoder: the low-level features projected to 48 channels, concatenated with the upsampled ASPP
  output, two 3x3 convs of 256 channels, a 1x1 classifier.
- output: `SegmentationOutput` with logits (B, classes, ceil(H / 4), ceil(W / 4)): the decoder's
  stride-4 grid, before any upsampling to the input size. No attentions, no stage grids.
- every conv is followed by a BatchNorm2d (no conv bias) except the classifier: 60 BN layers with
  17,872 channels; 5,816,567 parameters at 23 classes (the counts of the SkySeg paper, Sec. VI).
- backbone state-dict names follow torchvision's `mobilenet_v2().features` layout
  (`backbone.features.1.conv.0.1.weight`, ...).

At batch 1 the image-pooling BN (`IMAGE_POOLING_BN`) sees one value per channel, so batch
statistics are undefined there: adaptation must keep that layer on its stored statistics.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from skyseg_edge.models.base import SegmentationOutput, check_pixel_values, init_weights

#: MobileNetV2 inverted-residual settings (expansion t, channels c, repeats n, stride s), Table 2
#: of the MobileNetV2 paper, after the 32-channel stem.
MOBILENET_V2_SETTINGS: tuple[tuple[int, int, int, int], ...] = (
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
)
STEM_CHANNELS = 32
#: Index in `features` whose output is the decoder's low-level input (24 channels, stride 4).
LOW_LEVEL_FEATURE_INDEX = 3
OUTPUT_STRIDE = 16
#: Atrous rates of the 3x3 ASPP branches at output stride 16 (DeepLabv3, Sec. 3.3).
ASPP_RATES = (6, 12, 18)
ASPP_CHANNELS = 256
LOW_LEVEL_PROJECTION_CHANNELS = 48
DECODER_CHANNELS = 256
#: Dropout after the ASPP projection (training only), as in the common PyTorch DeepLabv3+.
ASPP_DROPOUT = 0.1

#: Module name of the image-pooling branch's BN, the one BN that sees a 1x1 map.
IMAGE_POOLING_BN = "aspp.pooling.bn"


class ConvBNReLU6(nn.Sequential):
    """Conv (no bias), BN, ReLU6 as torchvision's Conv2dNormActivation (children 0, 1, 2)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 1,
                 dilation: int = 1, groups: int = 1) -> None:
        padding = (kernel_size - 1) // 2 * dilation
        super().__init__(
            nn.Conv2d(
                in_channels, out_channels, kernel_size, stride, padding, dilation=dilation, groups=groups, bias=False
            ),
            nn.BatchNorm2d(out_channels),
            nn.ReLU6(inplace=True),
        )


class InvertedResidual(nn.Module):
    """MobileNetV2 block: 1x1 expand (t > 1), 3x3 depthwise, 1x1 linear projection; residual when shapes match."""

    def __init__(self, in_channels: int, out_channels: int, stride: int, dilation: int, expansion: int) -> None:
        super().__init__()
        hidden = in_channels * expansion
        layers: list[nn.Module] = []
        if expansion != 1:
            layers.append(ConvBNReLU6(in_channels, hidden, kernel_size=1))
        layers += [
            ConvBNReLU6(hidden, hidden, stride=stride, dilation=dilation, groups=hidden),
            nn.Conv2d(hidden, out_channels, kernel_size=1, bias=False),
            nn.BatchNorm2d(out_channels),
        ]
        self.conv = nn.Sequential(*layers)
        self.use_residual = stride == 1 and in_channels == out_channels

    def forward(self, x: Tensor) -> Tensor:
        return x + self.conv(x) if self.use_residual else self.conv(x)


class MobileNetV2Backbone(nn.Module):
    """(B, 3, H, W) -> low-level (B, 24, H/4, W/4) and high-level (B, 320, H/16, W/16) features (sizes rounded up)."""

    def __init__(self) -> None:
        super().__init__()
        layers: list[nn.Module] = [ConvBNReLU6(3, STEM_CHANNELS, stride=2)]
        in_channels, stride_so_far, dilation = STEM_CHANNELS, 2, 1
        for expansion, channels, repeats, stride in MOBILENET_V2_SETTINGS:
            first_dilation = dilation
            if stride_so_far == OUTPUT_STRIDE:
                # Past the output stride, strides become dilations (DeepLabv3, Sec. 3.2); the
                # group's first block keeps the dilation it had.
                stride, dilation = 1, dilation * stride
            else:
                stride_so_far *= stride
            for i in range(repeats):
                layers.append(
                    InvertedResidual(in_channels, channels, stride if i == 0 else 1,
                                     first_dilation if i == 0 else dilation, expansion)
                )
                in_channels = channels
        self.features = nn.Sequential(*layers)
        self.out_channels = in_channels
        self.low_level_channels = MOBILENET_V2_SETTINGS[1][1]

    def forward(self, pixel_values: Tensor) -> tuple[Tensor, Tensor]:
        low_level = self.features[: LOW_LEVEL_FEATURE_INDEX + 1](pixel_values)
        return low_level, self.features[LOW_LEVEL_FEATURE_INDEX + 1 :](low_level)


class ConvBNReLU(nn.Module):
    """Conv (no bias), BN, ReLU: the head's unit, (B, C_in, h, w) -> (B, C_out, h, w)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, dilation: int = 1) -> None:
        super().__init__()
        padding = (kernel_size - 1) // 2 * dilation
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size, padding=padding, dilation=dilation, bias=False)
        self.bn = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.relu(self.bn(self.conv(x)))


class ImagePooling(ConvBNReLU):
    """ASPP's image-level branch: global mean, 1x1 conv, BN, ReLU, broadcast back to (B, C_out, h, w)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(in_channels, out_channels, kernel_size=1)

    def forward(self, x: Tensor) -> Tensor:
        pooled = super().forward(x.mean(dim=(2, 3), keepdim=True))
        return pooled.expand(-1, -1, x.shape[2], x.shape[3])


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling: (B, 320, h, w) -> (B, 256, h, w)."""

    def __init__(self, in_channels: int) -> None:
        super().__init__()
        self.branches = nn.ModuleList(
            [ConvBNReLU(in_channels, ASPP_CHANNELS, kernel_size=1)]
            + [ConvBNReLU(in_channels, ASPP_CHANNELS, kernel_size=3, dilation=rate) for rate in ASPP_RATES]
        )
        self.pooling = ImagePooling(in_channels, ASPP_CHANNELS)
        self.project = ConvBNReLU((len(ASPP_RATES) + 2) * ASPP_CHANNELS, ASPP_CHANNELS, kernel_size=1)
        self.dropout = nn.Dropout(ASPP_DROPOUT)

    def forward(self, x: Tensor) -> Tensor:
        branches = [branch(x) for branch in self.branches] + [self.pooling(x)]
        return self.dropout(self.project(torch.cat(branches, dim=1)))


class Decoder(nn.Module):
    """Low-level (B, 24, H/4, W/4) and ASPP (B, 256, H/16, W/16) -> logits (B, classes, H/4, W/4)."""

    def __init__(self, low_level_channels: int, num_classes: int) -> None:
        super().__init__()
        self.low_level_projection = ConvBNReLU(low_level_channels, LOW_LEVEL_PROJECTION_CHANNELS, kernel_size=1)
        self.fuse = nn.Sequential(
            ConvBNReLU(ASPP_CHANNELS + LOW_LEVEL_PROJECTION_CHANNELS, DECODER_CHANNELS, kernel_size=3),
            ConvBNReLU(DECODER_CHANNELS, DECODER_CHANNELS, kernel_size=3),
        )
        self.classifier = nn.Conv2d(DECODER_CHANNELS, num_classes, kernel_size=1)

    def forward(self, low_level: Tensor, context: Tensor) -> Tensor:
        context = F.interpolate(context, size=low_level.shape[2:], mode="bilinear", align_corners=False)
        fused = torch.cat([context, self.low_level_projection(low_level)], dim=1)
        return self.classifier(self.fuse(fused))


class DeepLabV3Plus(nn.Module):
    """DeepLabv3+ / MobileNetV2; see the module docstring for the contract."""

    def __init__(self, name: str, num_classes: int) -> None:
        super().__init__()
        self.name = name
        self.num_classes = num_classes
        self.backbone = MobileNetV2Backbone()
        self.aspp = ASPP(self.backbone.out_channels)
        self.decoder = Decoder(self.backbone.low_level_channels, num_classes)
        init_weights(self, self.decoder.classifier)
        # Channels-last convs: 117 ms against 145 ms at 600x400, batch 1, 2 threads.
        self.to(memory_format=torch.channels_last)

    def forward(self, pixel_values: Tensor) -> SegmentationOutput:
        check_pixel_values(pixel_values, self.name)
        low_level, high_level = self.backbone(pixel_values)
        logits = self.decoder(low_level, self.aspp(high_level))
        return SegmentationOutput(logits=logits.contiguous())
