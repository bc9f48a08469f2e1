"""FLOPs of every model at every stored size, written to skyseg_edge/emulation/flops_table.py.

    python -m bench flops

The device profiles read their FLOPs from that table, never by counting at run time; this suite
(`emulation.calibrate.count_table`: the paper's SDD class count, one forward pass at batch 1 per
model and size) is how the table is regenerated after a model changes. --quick counts the same.
"""

from __future__ import annotations

from bench.harness import Options, markdown_table
from skyseg_edge.emulation.calibrate import COUNTED_NUM_CLASSES, COUNTED_SIZES_HW, TABLE_PATH, count_table, render_table
from skyseg_edge.emulation.device import MODEL_FAMILIES

NAME = "flops"
TITLE = "FLOP table: every model at every stored size"


def _size(size_hw: tuple[int, int]) -> str:
    return f"{size_hw[1]}x{size_hw[0]}"


def measure(options: Options) -> dict:
    table = count_table(list(MODEL_FAMILIES), COUNTED_SIZES_HW, COUNTED_NUM_CLASSES)
    TABLE_PATH.write_text(render_table(table, COUNTED_NUM_CLASSES))
    return {
        "num_classes": COUNTED_NUM_CLASSES,
        "table_path": str(TABLE_PATH),
        "flops": {name: {_size(size_hw): flops for size_hw, flops in counts.items()} for name, counts in table.items()},
    }


def markdown(result: dict) -> str:
    sizes = [_size(size_hw) for size_hw in COUNTED_SIZES_HW]
    rows = [[name, *(f"{counts[size] / 1e9:.2f} G" for size in sizes)] for name, counts in result["flops"].items()]
    return "\n".join([markdown_table(["model", *sizes], rows), "",
                      f"{result['num_classes']} classes; wrote {result['table_path']}"])
