"""Calibration of the device profiles: count FLOPs once, store them, predict the paper's figures.

`count_table` builds every model of `skyseg_edge.models` with the paper's SDD class count and
counts one forward pass (`skyseg_edge.models.count_flops`) at each stored size; `render_table`
is the source of flops_table.py, which nodes only read. `predictions` sets a device profile
against every TX2 latency of the paper. The bench suites run them:

    python -m bench flops          # rewrite flops_table.py (needs torch, the models)
    python -m bench calibration    # the paper's TX2 latencies against tx2-maxn
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from skyseg_edge.emulation.device import PAPER_TX2_LATENCIES, DeviceProfile

#: (H, W) sizes counted: every input size of the paper's settings (300x200 to 1200x800, W x H).
COUNTED_SIZES_HW: tuple[tuple[int, int], ...] = ((200, 300), (300, 400), (400, 600), (600, 800), (800, 1200))
#: The SDD setting's class count (the paper's calibration figures); the classifier is <1% of the FLOPs.
COUNTED_NUM_CLASSES = 23
COUNT_COMMAND = "python -m bench flops"
TABLE_PATH = Path(__file__).with_name("flops_table.py")
#: The profile whose latencies are the paper's figures (the paper names no TX2 power mode).
PAPER_DEVICE = "tx2-maxn"


def count_table(
    model_names: Sequence[str], sizes_hw: Sequence[tuple[int, int]], num_classes: int
) -> dict[str, dict[tuple[int, int], int]]:
    """FLOPs of every model at every size."""
    from skyseg_edge.models import count_flops, create

    table: dict[str, dict[tuple[int, int], int]] = {}
    for name in model_names:
        model = create(name, num_classes=num_classes)
        table[name] = {size_hw: count_flops(model, size_hw) for size_hw in sizes_hw}
    return table


def render_table(table: dict[str, dict[tuple[int, int], int]], num_classes: int) -> str:
    """The source text of flops_table.py."""
    lines = [
        '"""Stored FLOP counts (2 per multiply-add) of one forward pass at batch 1, by model and (H, W).',
        "",
        f"Produced by `{COUNT_COMMAND}` (skyseg_edge.models.count_flops,",
        f"{num_classes} classes); regenerate with that command, do not edit by hand.",
        '"""',
        "",
        f"NUM_CLASSES = {num_classes}",
        "",
        "FLOPS: dict[str, dict[tuple[int, int], int]] = {",
    ]
    for name, counts in table.items():
        lines.append(f'    "{name}": {{')
        lines += [f"        ({height}, {width}): {flops:_}," for (height, width), flops in counts.items()]
        lines.append("    },")
    lines.append("}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Prediction:
    label: str
    calibrates: bool
    paper_ms: float
    predicted_ms: float

    @property
    def error(self) -> float:
        return self.predicted_ms / self.paper_ms - 1.0


def predictions(device: DeviceProfile) -> list[Prediction]:
    """The device model against every TX2 latency of the paper."""
    return [
        Prediction(
            label=point.label,
            calibrates=point.calibrates,
            paper_ms=point.latency_ms,
            predicted_ms=device.inference_ms(point.model_name, point.input_hw, wall_ms=0.0),
        )
        for point in PAPER_TX2_LATENCIES
    ]
