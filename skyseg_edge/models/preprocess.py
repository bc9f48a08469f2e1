"""From a uint8 RGB image to the normalised float tensor the models take."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

#: ImageNet RGB mean and standard deviation on the 0..1 scale: the normalisation SegFormer and
#: MobileNetV2 were pre-trained with (torchvision / transformers' SegformerImageProcessor defaults).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def image_to_tensor(image: np.ndarray) -> Tensor:
    """uint8 RGB (H, W, 3) or (N, H, W, 3) -> float32 (1 or N, 3, H, W), ImageNet-normalised."""
    if image.dtype != np.uint8:
        raise TypeError(f"expected a uint8 RGB image, got dtype {image.dtype}")
    if image.ndim not in (3, 4) or image.shape[-1] != 3:
        raise ValueError(
            f"expected an RGB image (H, W, 3) or a batch (N, H, W, 3), got shape {image.shape}"
        )
    batch = image[None] if image.ndim == 3 else image
    # A read-only array (a memory-mapped view, a decoded message) is copied: torch wants writable memory.
    pixels = torch.from_numpy(np.require(batch, requirements=("C", "W"))).permute(0, 3, 1, 2).float()
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1) * 255.0
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1) * 255.0
    return ((pixels - mean) / std).contiguous()
