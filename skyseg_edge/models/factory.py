"""The model registry: one name per model of the SkySeg paper, and `create`."""

from __future__ import annotations

from typing import Literal

from torch import nn

from skyseg_edge.models.deeplab import DeepLabV3Plus
from skyseg_edge.models.segformer import SEGFORMER_CONFIGS, SegFormer

DEEPLAB_NAME = "deeplabv3plus-mobilenetv2"
#: Every model `create` builds: the leader's SegFormers (B1 in the paper, B0 / B2 for the size
#: comparison) and the followers' DeepLabv3+.
MODEL_NAMES: tuple[str, ...] = (*SEGFORMER_CONFIGS, DEEPLAB_NAME)


def check_name(name: str) -> None:
    """Raise ValueError listing the valid names unless `name` is one."""
    if name not in MODEL_NAMES:
        raise ValueError(f"unknown model {name!r}; valid models: {', '.join(MODEL_NAMES)}")


def family(name: str) -> Literal["segformer", "deeplab"]:
    """The architecture family of a model name."""
    check_name(name)
    return "segformer" if name in SEGFORMER_CONFIGS else "deeplab"


def create(name: str, num_classes: int) -> nn.Module:
    """A freshly initialised model in eval mode (call `.train()` to train it)."""
    check_name(name)
    if isinstance(num_classes, bool) or not isinstance(num_classes, int) or num_classes < 1:
        raise ValueError(f"num_classes must be a positive integer, got {num_classes!r}")
    if family(name) == "segformer":
        model: nn.Module = SegFormer(name, SEGFORMER_CONFIGS[name], num_classes)
    else:
        model = DeepLabV3Plus(name, num_classes)
    return model.eval()
