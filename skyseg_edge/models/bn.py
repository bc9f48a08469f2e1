"""The BatchNorm layout of a model: which BN layers, in which order, with how many channels.

The followers' BN-stat messages carry per-channel means and variances of every BN layer
concatenated in this order; the fingerprint lets a receiver check that the sender's model has
the same layout before it uses the numbers.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

from torch import nn

#: Hex digits kept of the SHA-256 digest: 64 bits, ample to tell layouts apart.
FINGERPRINT_HEX_DIGITS = 16


@dataclass(frozen=True)
class BnLayout:
    """names: module names of every BatchNorm2d, in registration order; channels: their widths."""

    names: tuple[str, ...]
    channels: tuple[int, ...]
    total_channels: int
    fingerprint: str

    @property
    def num_layers(self) -> int:
        return len(self.names)


def bn_layout(model: nn.Module) -> BnLayout:
    """The BN layout of any model; the fingerprint covers the model name, the names and the channels."""
    layers = [
        (name, module.num_features) for name, module in model.named_modules() if isinstance(module, nn.BatchNorm2d)
    ]
    names = tuple(name for name, _ in layers)
    channels = tuple(width for _, width in layers)
    model_name = getattr(model, "name", type(model).__name__)
    digest = hashlib.sha256(json.dumps([model_name, names, channels]).encode()).hexdigest()
    return BnLayout(names, channels, sum(channels), digest[:FINGERPRINT_HEX_DIGITS])
