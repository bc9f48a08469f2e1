"""Emulation of the onboard computer and the radio: a Jetson TX2 on a UAV link (DESIGN section 7).

Each UAV process keeps two clocks. The wall clock is what this machine took; the device clock
(`DeviceClock`) is what a TX2 on a UAV radio would have taken: forward passes advance it by the
device profile's FLOP-calibrated latency (`DeviceProfile`, `--board`), messages by the link
model (`LinkModel`, `--link`), and a received message moves it to the message's delivery time.

- `device`: device profiles (the boards of `--board`) and the latency model; `flops_table` the stored FLOP counts,
  `calibrate` counts them and predicts the paper's figures (`python -m bench flops`,
  `python -m bench calibration`).
- `clock`: `DeviceClock`, `StageTime`, `FrameTimes`, pacing.
- `link`: link profiles, their parser and the per-message scheduler (`python -m bench kernel`
  compares the model with a tbf-shaped link); `radio` one node's side of it (the Transport
  applies it, on the wall clock too under `--pace realtime`).
- `frame`: a frame's device-clock critical path, and a model-only prediction of one frame.
- `throttle`: compute threads (torch and OpenCV), core pinning, spreading processes over cores.
- `options`: the command-line options.

Importing this package needs neither torch nor zenoh.
"""

from skyseg_edge.emulation.clock import DeviceClock, FrameTimes, Pace, StageTime, transit_time
from skyseg_edge.emulation.device import (
    DEFAULT_DEVICE,
    DEVICE_PROFILES,
    DeviceProfile,
    get_device_profile,
    model_gflops,
)
from skyseg_edge.emulation.frame import FollowerPath, FramePrediction, critical_path_ms, predict_frame
from skyseg_edge.emulation.link import (
    DEFAULT_LINK,
    LINK_PROFILES,
    LinkModel,
    LinkProfile,
    Sharing,
    Transfer,
    parse_link_profile,
)
from skyseg_edge.emulation.options import EmulationSettings, add_emulation_arguments
from skyseg_edge.emulation.throttle import (
    CpuShare,
    apply_cpu_share,
    pin_to_cores,
    set_compute_threads,
    spread_processes,
    thread_environment,
)

__all__ = [
    "DEFAULT_DEVICE",
    "DEFAULT_LINK",
    "DEVICE_PROFILES",
    "LINK_PROFILES",
    "CpuShare",
    "DeviceClock",
    "DeviceProfile",
    "EmulationSettings",
    "FollowerPath",
    "FramePrediction",
    "FrameTimes",
    "LinkModel",
    "LinkProfile",
    "Pace",
    "Sharing",
    "StageTime",
    "Transfer",
    "add_emulation_arguments",
    "apply_cpu_share",
    "pin_to_cores",
    "set_compute_threads",
    "critical_path_ms",
    "get_device_profile",
    "model_gflops",
    "parse_link_profile",
    "predict_frame",
    "spread_processes",
    "thread_environment",
    "transit_time",
]
