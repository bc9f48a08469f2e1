"""Segmentation models of the SkySeg paper: SegFormer B0/B1/B2 (leader) and DeepLabv3+ / MobileNetV2 (followers).

    model = create("segformer-b1", num_classes=23)
    with torch.inference_mode():
        out = model(image_to_tensor(image), output_attentions=True)  # SegmentationOutput

Also: fp16 checkpoints with metadata (`save_checkpoint`, `load_checkpoint`), the shipped ones
(`DEFAULT_WEIGHTS`, `shipped_weights` per data set), the BN layout the followers' BN-stat messages
rely on (`bn_layout`), FLOPs (`count_flops`), a model's sizes and speed (`describe`) and the torch
device it runs on (`torch_device`).
"""

from skyseg_edge.models.base import SegmentationOutput
from skyseg_edge.models.bn import BnLayout, bn_layout
from skyseg_edge.models.checkpoint import Checkpoint, CheckpointInfo, load_checkpoint, read_checkpoint_info, save_checkpoint
from skyseg_edge.models.deeplab import IMAGE_POOLING_BN
from skyseg_edge.models.device import torch_device
from skyseg_edge.models.summary import describe
from skyseg_edge.models.factory import MODEL_NAMES, create, family
from skyseg_edge.models.flops import count_flops
from skyseg_edge.models.preprocess import IMAGENET_MEAN, IMAGENET_STD, image_to_tensor
from skyseg_edge.models.shipped import DEFAULT_WEIGHTS, shipped_weights

__all__ = [
    "DEFAULT_WEIGHTS",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "IMAGE_POOLING_BN",
    "MODEL_NAMES",
    "BnLayout",
    "Checkpoint",
    "CheckpointInfo",
    "SegmentationOutput",
    "bn_layout",
    "count_flops",
    "create",
    "describe",
    "family",
    "image_to_tensor",
    "load_checkpoint",
    "read_checkpoint_info",
    "save_checkpoint",
    "shipped_weights",
    "torch_device",
]
