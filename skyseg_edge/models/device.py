"""Where the models compute: the torch device a node's `--torch-device` names, checked against
what this torch can use (`cpu` always; `cuda[:N]` only with a CUDA build and a GPU N)."""

from __future__ import annotations

import torch


def torch_device(name: str) -> torch.device:
    """The torch device `name` (`cpu`, `cuda`, `cuda:N`); ValueError saying why this torch cannot
    use it."""
    device = torch.device(name)
    if device.type == "cpu":
        return device
    if device.type != "cuda":
        raise ValueError(f"expected cpu, cuda or cuda:N, got {name!r}")
    if not torch.cuda.is_available():
        build = "a CPU-only build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}, no GPU found"
        raise ValueError(f"{name}: this torch ({torch.__version__}, {build}) cannot use CUDA; use cpu")
    count = torch.cuda.device_count()
    if device.index is not None and device.index >= count:
        raise ValueError(f"{name}: this machine has {count} CUDA device(s), cuda:0..cuda:{count - 1}")
    return device
