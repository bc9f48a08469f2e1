"""Device profiles: how long a model's forward pass takes on the emulated onboard computer.

Latency model (docs/emulation.md has the calibration and its errors). Per model family, the
device runs at one effective throughput, fixed by the paper's Jetson TX2 figure for that family
at 600x400:

    latency_ms(model, size) = reference_ms * gflops(model, size) / gflops(reference model, 600x400)

`gflops` comes from the stored FLOP table (`flops_table.py`, produced by
`python -m bench flops`), never from counting at run time. A slower power
mode multiplies every latency by its clock ratio. The `host` profile has no model: device time is
the measured wall time.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from skyseg_edge.emulation import flops_table

#: Input size of the paper's TX2 latency figures for the SDD setting (600x400, W x H).
SDD_INPUT_HW = (400, 600)
#: The paper's (SkySeg, Evaluation / Inference latency) TX2 figures per frame stage, SDD-C:
#: "leader UAV: 374.333ms, follower UAVs: 172.614ms".
TX2_SEGFORMER_B1_600X400_MS = 374.333
TX2_DEEPLABV3PLUS_600X400_MS = 172.614

#: Jetson TX2 GPU clock ceilings of the nvpmodel modes (NVIDIA L4T Development Guide, "Power
#: Management for Jetson TX2 Series Devices"): MAXN (mode 0) 1.30 GHz, MAXQ (mode 1) 0.85 GHz.
TX2_MAXN_GPU_GHZ = 1.30
TX2_MAXQ_GPU_GHZ = 0.85

#: Model families: one effective throughput each. The factory names of `skyseg_edge.models`.
MODEL_FAMILIES: dict[str, str] = {
    "segformer-b0": "segformer",
    "segformer-b1": "segformer",
    "segformer-b2": "segformer",
    "deeplabv3plus-mobilenetv2": "deeplab",
}


def model_family(model_name: str) -> str:
    """The family whose calibration `model_name` uses."""
    if model_name not in MODEL_FAMILIES:
        raise ValueError(f"no device latency model for {model_name!r}; known models: {', '.join(MODEL_FAMILIES)}")
    return MODEL_FAMILIES[model_name]


def _megapixels(input_hw: tuple[int, int]) -> float:
    height, width = input_hw
    return height * width / 1e6


@functools.lru_cache(maxsize=None)
def _pixel_polynomial(model_name: str) -> np.ndarray:
    """Least-squares GFLOPs = c0 + c1 * megapixels + c2 * megapixels^2 over a model's stored sizes.

    Convolutions and MLPs grow with the pixel count; SegFormer's attention with its square
    (queries and spatially reduced keys both grow with the pixels).
    """
    entries = flops_table.FLOPS[model_name]
    megapixels = np.array([_megapixels(size_hw) for size_hw in entries])
    gflops = np.array(list(entries.values()), dtype=float) / 1e9
    basis = np.stack([np.ones_like(megapixels), megapixels, megapixels**2], axis=1)
    coefficients, *_ = np.linalg.lstsq(basis, gflops, rcond=None)
    return coefficients


def model_gflops(model_name: str, input_hw: tuple[int, int]) -> float:
    """GFLOPs (2 per multiply-add) of one forward pass at `input_hw` = (height, width).

    The stored count where the table has the size; otherwise the pixel polynomial fitted to the
    model's stored sizes.
    """
    if model_name not in flops_table.FLOPS:
        raise ValueError(f"no stored FLOP counts for {model_name!r}; known: {', '.join(flops_table.FLOPS)}")
    height, width = input_hw
    if height <= 0 or width <= 0:
        raise ValueError(f"input size must be positive, got {height}x{width} (HxW)")
    stored = flops_table.FLOPS[model_name].get((height, width))
    if stored is not None:
        return stored / 1e9
    megapixels = _megapixels(input_hw)
    c0, c1, c2 = _pixel_polynomial(model_name)
    return float(c0 + c1 * megapixels + c2 * megapixels**2)


@dataclass(frozen=True)
class FamilyCalibration:
    """One measured latency that fixes a family's effective throughput."""

    model_name: str
    input_hw: tuple[int, int]
    latency_ms: float
    source: str

    @property
    def throughput_gflop_s(self) -> float:
        return model_gflops(self.model_name, self.input_hw) / (self.latency_ms / 1000.0)


TX2_CALIBRATION: dict[str, FamilyCalibration] = {
    "segformer": FamilyCalibration(
        model_name="segformer-b1",
        input_hw=SDD_INPUT_HW,
        latency_ms=TX2_SEGFORMER_B1_600X400_MS,
        source="SkySeg paper, TX2 leader UAV on SDD-C",
    ),
    "deeplab": FamilyCalibration(
        model_name="deeplabv3plus-mobilenetv2",
        input_hw=SDD_INPUT_HW,
        latency_ms=TX2_DEEPLABV3PLUS_600X400_MS,
        source="SkySeg paper, TX2 follower UAV on SDD-C",
    ),
}


@dataclass(frozen=True)
class DeviceProfile:
    """An emulated onboard computer.

    calibration: per model family; empty for a profile whose device time is the wall time.
    slowdown: multiplies every modelled latency (a power mode's clock ratio).
    """

    name: str
    description: str
    calibration: dict[str, FamilyCalibration] = field(default_factory=dict, hash=False)
    slowdown: float = 1.0

    @property
    def is_wall_clock(self) -> bool:
        return not self.calibration

    def inference_ms(self, model_name: str, input_hw: tuple[int, int], wall_ms: float) -> float:
        """Device time of one forward pass of `model_name` at `input_hw` that took `wall_ms` here."""
        if self.is_wall_clock:
            return wall_ms
        reference = self.calibration[model_family(model_name)]
        ratio = model_gflops(model_name, input_hw) / model_gflops(reference.model_name, reference.input_hw)
        return reference.latency_ms * ratio * self.slowdown


DEVICE_PROFILES: dict[str, DeviceProfile] = {
    profile.name: profile
    for profile in (
        DeviceProfile(
            name="tx2-maxn",
            description="Jetson TX2, nvpmodel MAXN (GPU 1.30 GHz): the paper's TX2 figures",
            calibration=TX2_CALIBRATION,
        ),
        DeviceProfile(
            name="tx2-maxq",
            description="Jetson TX2, nvpmodel MAXQ (GPU 0.85 GHz): MAXN latencies times the GPU clock ratio",
            calibration=TX2_CALIBRATION,
            slowdown=TX2_MAXN_GPU_GHZ / TX2_MAXQ_GPU_GHZ,
        ),
        DeviceProfile(name="host", description="this machine: device time is wall time"),
    )
}

DEFAULT_DEVICE = "tx2-maxn"


def get_device_profile(name: str) -> DeviceProfile:
    if name not in DEVICE_PROFILES:
        raise ValueError(f"unknown device profile {name!r}; known: {', '.join(DEVICE_PROFILES)}")
    return DEVICE_PROFILES[name]


@dataclass(frozen=True)
class PaperLatency:
    """A TX2 latency figure of the paper, used to calibrate (`calibrates`) or to validate."""

    label: str
    model_name: str
    input_hw: tuple[int, int]
    latency_ms: float
    calibrates: bool


#: Every TX2 latency of the paper (Evaluation, Tables II and III and "Inference latency").
#: FloodNet frames are 400x300. The paper gives no input size for the single-UAV "high-cost
#: sensor" baselines; twice the low-definition side is assumed, as in DESIGN for SDD (1200x800).
_B1, _DEEPLAB = "segformer-b1", "deeplabv3plus-mobilenetv2"
PAPER_TX2_LATENCIES: tuple[PaperLatency, ...] = (
    PaperLatency("SDD leader, SegFormer-B1 600x400", _B1, (400, 600), TX2_SEGFORMER_B1_600X400_MS, True),
    PaperLatency("SDD follower, DeepLabv3+ 600x400", _DEEPLAB, (400, 600), TX2_DEEPLABV3PLUS_600X400_MS, True),
    PaperLatency("SDD single UAV, SegFormer-B1 1200x800", _B1, (800, 1200), 1980.011, False),
    PaperLatency("SDD single UAV, DeepLabv3+ 1200x800", _DEEPLAB, (800, 1200), 837.178, False),
    PaperLatency("FloodNet leader, SegFormer-B1 400x300", _B1, (300, 400), 344.098, False),
    PaperLatency("FloodNet follower, DeepLabv3+ 400x300", _DEEPLAB, (300, 400), 153.880, False),
    PaperLatency("FloodNet single UAV, SegFormer-B1 800x600", _B1, (600, 800), 1820.024, False),
    PaperLatency("FloodNet single UAV, DeepLabv3+ 800x600", _DEEPLAB, (600, 800), 760.167, False),
)
