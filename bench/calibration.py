"""The device model against the paper: every TX2 latency figure against the tx2-maxn profile.

    python -m bench calibration

Two figures calibrate the profile (one per model family), the others validate it; the FLOPs are
the stored ones (skyseg_edge/emulation/flops_table.py, `python -m bench flops`). No model runs.
"""

from __future__ import annotations

from bench.harness import Options, markdown_table
from skyseg_edge.emulation.calibrate import PAPER_DEVICE, predictions
from skyseg_edge.emulation.device import DEVICE_PROFILES, PAPER_TX2_LATENCIES, model_gflops

NAME = "calibration"
TITLE = "Device model: the paper's TX2 latencies against tx2-maxn"


def measure(options: Options) -> dict:
    device = DEVICE_PROFILES[PAPER_DEVICE]
    figures = [
        {"label": point.label, "calibrates": point.calibrates, "gflops": model_gflops(point.model_name, point.input_hw),
         "paper_ms": prediction.paper_ms, "model_ms": prediction.predicted_ms, "error": prediction.error}
        for point, prediction in zip(PAPER_TX2_LATENCIES, predictions(device), strict=True)
    ]
    calibration = {
        family: {"model_name": point.model_name, "input_hw": list(point.input_hw), "latency_ms": point.latency_ms,
                 "throughput_gflop_s": point.throughput_gflop_s}
        for family, point in device.calibration.items()
    }
    return {"device": device.name, "figures": figures, "calibration": calibration}


def markdown(result: dict) -> str:
    rows = [[figure["label"], "calibrates" if figure["calibrates"] else "validates", f"{figure['gflops']:.2f}",
             f"{figure['paper_ms']:.1f}", f"{figure['model_ms']:.1f}", f"{figure['error']:+.1%}"]
            for figure in result["figures"]]
    lines = [f"device {result['device']}", "",
             markdown_table(["paper figure", "role", "GFLOPs", "paper ms", "model ms", "error"], rows,
                            right={2, 3, 4, 5}), ""]
    lines += [
        f"{family}: {point['model_name']} {point['input_hw'][1]}x{point['input_hw'][0]} "
        f"{point['latency_ms']} ms, effective throughput {point['throughput_gflop_s']:.1f} GFLOP/s"
        for family, point in result["calibration"].items()
    ]
    return "\n".join(lines)
