"""Weights from outside the project: a transformers SegFormer / MiT checkpoint folder and
torchvision's MobileNetV2 ImageNet weights. Nothing is downloaded: the files must be on disk.

- A transformers folder (`save_pretrained` layout): `config.json` with `"model_type": "segformer"`
  and `model.safetensors` (or `pytorch_model.bin`). `read_hf_segformer` names the project's model
  whose architecture the config describes (`SEGFORMER_CONFIGS`; another variant is an error
  naming what differs) and returns the tensors under the project's state-dict names, which are
  transformers' checkpoint names: `SegformerForSemanticSegmentation` files (`segformer.encoder.*`,
  `decode_head.*`) load as they are; a MiT encoder (`SegformerForImageClassification`, the
  `nvidia/mit-b*` checkpoints: `segformer.encoder.*` and an ImageNet `classifier.*`, or
  `SegformerModel`: `encoder.*`) gives the encoder only.
- torchvision's `mobilenet_v2` weights file (`torch.save` of its state dict: `features.0` ..
  `features.18`, `classifier.1`): `features.0` .. `features.17` are DeepLabv3+'s backbone
  (`backbone.features.*`, the same module layout); the 1280-channel `features.18` and the
  ImageNet classifier have no place in DeepLabv3+ and are left out.

- A checkpoint of this project (`models.checkpoint`, such as a shipped one): the same model, so a
  model trained on one world is fine-tuned on another.

`init_from_pretrained(model, path)` loads what fits into a fresh model of `create` (training's
`--init`): every pretrained tensor must have a place of the same shape, and every encoder /
backbone tensor of the model must be given; the decoder keeps its fresh initialisation unless the
source has a decode head with the model's class count.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor, nn

from skyseg_edge.models.factory import DEEPLAB_NAME, family
from skyseg_edge.models.segformer import SEGFORMER_CONFIGS

HF_CONFIG = "config.json"
HF_WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin")
#: Fields of transformers' SegformerConfig that fix the architecture, with the project's names.
HF_ARCHITECTURE_FIELDS = {
    "hidden_sizes": "hidden_sizes",
    "depths": "depths",
    "num_attention_heads": "num_attention_heads",
    "sr_ratios": "sr_ratios",
    "patch_sizes": "patch_sizes",
    "strides": "strides",
}
#: The decoder's width only matters when the folder holds a decode head.
HF_DECODER_FIELD = "decoder_hidden_size"
#: transformers' SegformerConfig defaults (those of MiT-b0), for a config.json that leaves a field out.
HF_DEFAULTS = {"hidden_sizes": [32, 64, 160, 256], "depths": [2, 2, 2, 2], "num_attention_heads": [1, 2, 5, 8],
               "sr_ratios": [8, 4, 2, 1], "patch_sizes": [7, 3, 3, 3], "strides": [4, 2, 2, 2],
               "mlp_ratios": [4, 4, 4, 4], HF_DECODER_FIELD: 256}
#: torchvision's MobileNetV2 blocks that DeepLabv3+ uses as its backbone (`features[0:18]`).
MOBILENET_V2_BACKBONE_BLOCKS = 18
SEGFORMER_ENCODER_PREFIX = "segformer.encoder."
SEGFORMER_DECODER_PREFIX = "decode_head."
DEEPLAB_BACKBONE_PREFIX = "backbone."


class PretrainedError(ValueError):
    """Pretrained weights that cannot be read or do not fit: the message says which and why."""


@dataclass(frozen=True)
class HfSegformer:
    """A transformers SegFormer folder, read: the project's model name, the tensors under the
    project's names, and the class names of its decode head (none for a MiT encoder)."""

    model_name: str
    state_dict: dict[str, Tensor]
    class_names: tuple[str, ...] = ()
    config: dict = field(default_factory=dict)

    @property
    def has_decode_head(self) -> bool:
        return any(name.startswith(SEGFORMER_DECODER_PREFIX) for name in self.state_dict)


def _hf_model_name(config: dict, directory: Path, with_decoder: bool) -> str:
    config = {**HF_DEFAULTS, **config}
    given = {ours: tuple(config[theirs]) for theirs, ours in HF_ARCHITECTURE_FIELDS.items()}
    for name, ours in SEGFORMER_CONFIGS.items():
        if (all(getattr(ours, field_name) == value for field_name, value in given.items())
                and tuple(config["mlp_ratios"]) == (ours.mlp_ratio,) * 4
                and (not with_decoder or config[HF_DECODER_FIELD] == ours.decoder_hidden_size)):
            return name
    described = ", ".join(f"{key} {list(value)}" for key, value in given.items() if key in ("hidden_sizes", "depths"))
    if with_decoder:
        described += f", {HF_DECODER_FIELD} {config[HF_DECODER_FIELD]}"
    raise PretrainedError(
        f"{directory / HF_CONFIG} describes a SegFormer ({described}) that is none of this project's "
        f"{', '.join(SEGFORMER_CONFIGS)} (docs/models.md)"
    )


def _load_tensors(path: Path) -> dict[str, Tensor]:
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            return load_file(str(path))
        tensors = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # safetensors and torch each raise their own types
        first = next((line for line in str(error).splitlines() if line.strip()), type(error).__name__)
        raise PretrainedError(f"cannot read {path}: {first}") from error
    if not isinstance(tensors, dict) or not all(isinstance(v, Tensor) for v in tensors.values()):
        raise PretrainedError(f"{path} is not a state dict (a mapping of names to tensors)")
    return tensors


def read_hf_segformer(directory: str | os.PathLike[str]) -> HfSegformer:
    """The SegFormer of a transformers `save_pretrained` folder, under the project's names."""
    directory = Path(directory)
    if not (directory / HF_CONFIG).is_file():
        raise PretrainedError(f"{directory} is not a transformers checkpoint folder: it has no {HF_CONFIG}")
    try:
        config = json.loads((directory / HF_CONFIG).read_text())
    except (OSError, ValueError) as error:
        raise PretrainedError(f"cannot read {directory / HF_CONFIG}: {error}") from None
    if not isinstance(config, dict) or config.get("model_type") != "segformer":
        kind = config.get("model_type") if isinstance(config, dict) else None
        raise PretrainedError(f"{directory / HF_CONFIG} is a {kind!r} model, not a SegFormer (model_type segformer)")
    weights = next((directory / name for name in HF_WEIGHT_FILES if (directory / name).is_file()), None)
    if weights is None:
        raise PretrainedError(f"{directory} has no weights: expected {' or '.join(HF_WEIGHT_FILES)} "
                              "(sharded checkpoints are not read)")
    tensors = _load_tensors(weights)
    state_dict: dict[str, Tensor] = {}
    for name, tensor in tensors.items():
        if name.startswith("encoder."):  # SegformerModel: the encoder without the task model's prefix
            name = "segformer." + name
        if name.startswith(SEGFORMER_ENCODER_PREFIX) or name.startswith(SEGFORMER_DECODER_PREFIX):
            state_dict[name] = tensor
        elif not name.startswith("classifier."):  # the MiT ImageNet head has no place here
            raise PretrainedError(f"{weights} holds {name!r}, which is no SegFormer encoder or decode head tensor")
    if not any(name.startswith(SEGFORMER_ENCODER_PREFIX) for name in state_dict):
        raise PretrainedError(f"{weights} holds no SegFormer encoder tensors (segformer.encoder.*)")
    with_decoder = any(name.startswith(SEGFORMER_DECODER_PREFIX) for name in state_dict)
    model_name = _hf_model_name(config, directory, with_decoder)
    class_names: tuple[str, ...] = ()
    if with_decoder:
        labels = config.get("id2label") or {}
        count = state_dict["decode_head.classifier.weight"].shape[0]
        class_names = tuple(str(labels.get(str(i), labels.get(i, f"class-{i}"))) for i in range(count))
    return HfSegformer(model_name, state_dict, class_names, config)


def read_torchvision_mobilenet_v2(path: str | os.PathLike[str]) -> dict[str, Tensor]:
    """torchvision's `mobilenet_v2` state dict file -> DeepLabv3+'s backbone tensors (`backbone.features.*`)."""
    path = Path(path)
    tensors = _load_tensors(path)
    blocks = {name.split(".")[1] for name in tensors if name.startswith("features.")}
    expected = {str(i) for i in range(MOBILENET_V2_BACKBONE_BLOCKS + 1)}
    if blocks != expected:
        raise PretrainedError(f"{path} is not torchvision's mobilenet_v2 weights: expected features.0 .. "
                              f"features.{MOBILENET_V2_BACKBONE_BLOCKS} and classifier.1")
    return {
        DEEPLAB_BACKBONE_PREFIX + name: tensor for name, tensor in tensors.items()
        if name.startswith("features.") and int(name.split(".")[1]) < MOBILENET_V2_BACKBONE_BLOCKS
    }


def _load_fitting(model: nn.Module, tensors: dict[str, Tensor], required_prefix: str, source: Path) -> list[str]:
    own = model.state_dict()
    for name, tensor in tensors.items():
        if name not in own:
            raise PretrainedError(f"{source}: {name!r} has no place in {model.name}")
        if tuple(tensor.shape) != tuple(own[name].shape):
            raise PretrainedError(f"{source}: {name!r} is {tuple(tensor.shape)}, {model.name} has "
                                  f"{tuple(own[name].shape)}")
    missing = [name for name in own if name.startswith(required_prefix) and name not in tensors]
    if missing:
        raise PretrainedError(f"{source} lacks {len(missing)} tensors of {model.name}'s {required_prefix.rstrip('.')}, "
                              f"such as {missing[0]!r}")
    with torch.no_grad():
        for name, tensor in tensors.items():
            own[name].copy_(tensor.to(own[name].dtype))
    return sorted(tensors)


def _project_checkpoint(path: Path):
    """The project's checkpoint at `path` (`models.checkpoint.Checkpoint`), or None where `path`
    is no such file (a folder, another torch file); one that claims to be and fails is an error."""
    from skyseg_edge.models.checkpoint import load_checkpoint, read_checkpoint_info

    if not path.is_file():
        return None
    try:
        read_checkpoint_info(path)
    except ValueError:
        return None
    try:
        return load_checkpoint(path)
    except ValueError as error:
        raise PretrainedError(str(error)) from None


def init_from_pretrained(model: nn.Module, path: str | os.PathLike[str]) -> dict:
    """Load pretrained weights into a fresh model of `create`; returns what was loaded, as plain
    values (for the training summary). SegFormer models take a transformers folder, DeepLabv3+
    torchvision's MobileNetV2 file. A decode head is taken only when its class count is the
    model's (a head for other classes is dropped, as fine-tuning on a new data set needs). A
    checkpoint of this project gives its whole model to any role that trains the same model."""
    path = Path(path)
    own = _project_checkpoint(path)
    if own is not None:
        if own.model.name != model.name:
            raise PretrainedError(f"{path} holds a {own.model.name}, not the {model.name} this role trains")
        prefix = SEGFORMER_ENCODER_PREFIX if family(model.name) == "segformer" else DEEPLAB_BACKBONE_PREFIX
        tensors = own.model.state_dict()
        head = own.model.num_classes == model.num_classes
        if not head:
            tensors = {k: v for k, v in tensors.items() if k.startswith(prefix)}
        loaded = _load_fitting(model, tensors, prefix, path)
        kind = "skyseg-edge checkpoint" + ("" if head else f" ({prefix.rstrip('.')} only: other classes)")
        return {"path": str(path), "kind": kind, "tensors": len(loaded)}
    if family(model.name) == "segformer":
        if not path.is_dir():
            raise PretrainedError(f"{model.name} starts from a transformers SegFormer / MiT checkpoint folder or "
                                  f"a checkpoint of this project; {path} is neither")
        read = read_hf_segformer(path)
        if read.model_name != model.name:
            raise PretrainedError(f"{path} holds a {read.model_name}, not the {model.name} this role trains")
        tensors = read.state_dict
        head = read.has_decode_head and len(read.class_names) == model.num_classes
        if not head:
            tensors = {k: v for k, v in tensors.items() if k.startswith(SEGFORMER_ENCODER_PREFIX)}
        loaded = _load_fitting(model, tensors, SEGFORMER_ENCODER_PREFIX, path)
        kind = "transformers segformer" + (" with its decode head" if head else " encoder")
    else:
        if path.is_dir():
            raise PretrainedError(f"{DEEPLAB_NAME} starts from torchvision's mobilenet_v2 weights file; "
                                  f"{path} is a folder")
        if not path.is_file():
            raise PretrainedError(f"no file {path}")
        loaded = _load_fitting(model, read_torchvision_mobilenet_v2(path), DEEPLAB_BACKBONE_PREFIX, path)
        kind = "torchvision mobilenet_v2 backbone"
    return {"path": str(path), "kind": kind, "tensors": len(loaded)}
