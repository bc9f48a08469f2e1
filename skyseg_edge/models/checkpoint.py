"""fp16 checkpoints: the weights and what it takes to rebuild and trust them.

A checkpoint file is one `torch.save` dict of plain python values and tensors (it loads with
`weights_only=True`):

    format_version  int, FORMAT_VERSION
    model_name      str, a name of `MODEL_NAMES`
    num_classes     int
    class_names     list[str], one per class
    training        dict of plain values: how the weights were trained (data, epochs, ...)
    state_dict      the model's state dict, floating-point tensors as fp16, contiguous
    norm_stats      dict[str, fp32 tensor]: source statistics for test-time adaptation
    temperature     float > 0, optional (1.0 when absent): the confidence temperature the
                    probabilities are taken at, softmax(logits / temperature), fitted on the
                    validation split by `skyseg-edge models calibrate` (`training.calibration`)
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from skyseg_edge.atomic import atomic_path
from skyseg_edge.models.factory import MODEL_NAMES, create

FORMAT_VERSION = 1
_REQUIRED_KEYS = ("format_version", "model_name", "num_classes", "class_names", "training", "state_dict", "norm_stats")


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint: the model (fp32, eval mode) and its metadata."""

    model: nn.Module
    model_name: str
    num_classes: int
    class_names: tuple[str, ...]
    training: dict[str, Any] = field(default_factory=dict)
    norm_stats: dict[str, Tensor] = field(default_factory=dict)
    temperature: float = 1.0


def save_checkpoint(
    path: str | os.PathLike[str],
    model: nn.Module,
    *,
    class_names: Sequence[str],
    training: dict[str, Any] | None = None,
    norm_stats: dict[str, Tensor] | None = None,
    temperature: float = 1.0,
) -> None:
    """Write `model` (a model of `create`) as an fp16 checkpoint; the file appears atomically."""
    _check_temperature(temperature, "the temperature")
    class_names = list(class_names)
    if len(class_names) != model.num_classes or not all(isinstance(name, str) for name in class_names):
        raise ValueError(
            f"{model.name} has {model.num_classes} classes: give that many class names, got {class_names!r}"
        )
    training = dict(training or {})
    _check_plain(training, "training")
    norm_stats = dict(norm_stats or {})
    for key, value in norm_stats.items():
        if not isinstance(key, str) or not isinstance(value, Tensor):
            raise TypeError(f"norm_stats maps names to tensors, got {key!r}: {type(value).__name__}")
    payload = {
        "format_version": FORMAT_VERSION,
        "model_name": model.name,
        "num_classes": model.num_classes,
        "class_names": class_names,
        "training": training,
        "state_dict": {name: _fp16(tensor) for name, tensor in model.state_dict().items()},
        "norm_stats": {name: stat.detach().to("cpu", torch.float32).contiguous() for name, stat in norm_stats.items()},
        "temperature": float(temperature),
    }
    with atomic_path(path) as partial:
        torch.save(payload, partial)


@dataclass(frozen=True)
class CheckpointInfo:
    """What a checkpoint is, without its model: read by `read_checkpoint_info`."""

    model_name: str
    num_classes: int
    class_names: tuple[str, ...]


def read_checkpoint_info(path: str | os.PathLike[str]) -> CheckpointInfo:
    """The model name and classes of a checkpoint, without building the model: the file is
    memory-mapped, so its tensors are not read. Errors as `load_checkpoint`'s."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as error:
        raise ValueError(f"checkpoint {path} cannot be read as a torch file: {_load_failure(error)}") from error
    _check_payload(payload, path)
    return CheckpointInfo(payload["model_name"], payload["num_classes"], tuple(payload["class_names"]))


def load_checkpoint(
    path: str | os.PathLike[str],
    *,
    expected_model: str | None = None,
    expected_num_classes: int | None = None,
    map_location: str | torch.device = "cpu",
) -> Checkpoint:
    """Read a checkpoint, check it is the expected model, and rebuild the model in fp32, eval mode."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:
        raise ValueError(f"checkpoint {path} cannot be read as a torch file: {_load_failure(error)}") from error
    _check_payload(payload, path)
    model_name, num_classes = payload["model_name"], payload["num_classes"]
    if expected_model is not None and model_name != expected_model:
        raise ValueError(f"checkpoint {path} holds model {model_name!r}, expected {expected_model!r}")
    if expected_num_classes is not None and num_classes != expected_num_classes:
        raise ValueError(f"checkpoint {path} has {num_classes} classes, expected {expected_num_classes}")
    model = create(model_name, num_classes)
    state_dict = {
        name: tensor.float() if tensor.is_floating_point() else tensor for name, tensor in payload["state_dict"].items()
    }
    try:
        model.load_state_dict(state_dict, strict=True)
    except RuntimeError as error:
        raise ValueError(
            f"checkpoint {path}: weights do not fit {model_name} with {num_classes} classes: {error}"
        ) from error
    return Checkpoint(
        model=model.to(map_location).eval(),
        model_name=model_name,
        num_classes=num_classes,
        class_names=tuple(payload["class_names"]),
        training=payload["training"],
        norm_stats=payload["norm_stats"],
        temperature=float(payload.get("temperature", 1.0)),
    )


def _load_failure(error: Exception) -> str:
    """What `torch.load` found wrong, in one short sentence (its own messages run to paragraphs)."""
    if isinstance(error, EOFError):
        return "it is empty or cut short"
    if isinstance(error, pickle.UnpicklingError):
        return "it is not a torch file, or holds more than tensors and plain values"
    first = next((line for line in str(error).splitlines() if line.strip()), type(error).__name__)
    return first.split(". ")[0].rstrip(".")


def _fp16(tensor: Tensor) -> Tensor:
    """fp16 for floating-point tensors (BN's integer batch counter stays as it is), contiguous, on the CPU."""
    tensor = tensor.detach().to("cpu")
    return (tensor.half() if tensor.is_floating_point() else tensor).contiguous()


def _check_payload(payload: object, path: Path) -> None:
    if not isinstance(payload, dict) or any(key not in payload for key in _REQUIRED_KEYS):
        raise ValueError(
            f"checkpoint {path} is not a skyseg-edge checkpoint (expected the keys {', '.join(_REQUIRED_KEYS)})"
        )
    if payload["format_version"] != FORMAT_VERSION:
        raise ValueError(
            f"checkpoint {path} has format version {payload['format_version']}, this reader knows {FORMAT_VERSION}"
        )
    if payload["model_name"] not in MODEL_NAMES:
        raise ValueError(
            f"checkpoint {path} holds unknown model {payload['model_name']!r}; valid models: {', '.join(MODEL_NAMES)}"
        )
    if len(payload["class_names"]) != payload["num_classes"]:
        raise ValueError(
            f"checkpoint {path} names {len(payload['class_names'])} classes but has {payload['num_classes']}"
        )
    _check_temperature(payload.get("temperature", 1.0), f"checkpoint {path}: its temperature")


def _check_temperature(value: object, what: str) -> None:
    """ValueError unless `value` is a positive finite number (a bool is not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < value < float("inf"):
        raise ValueError(f"{what} must be a positive finite number, got {value!r}")


def _check_plain(value: object, where: str) -> None:
    """Raise TypeError unless `value` is built of None, bool, int, float, str, lists, tuples and str-keyed dicts."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            _check_plain(item, f"{where}[{i}]")
        return
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str):
                raise TypeError(f"{where}: keys must be strings, got {key!r}")
            _check_plain(item, f"{where}[{key!r}]")
        return
    raise TypeError(f"{where} is a {type(value).__name__}; checkpoint metadata must be plain python values")
