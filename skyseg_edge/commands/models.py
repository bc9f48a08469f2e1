"""List the segmentation models with their sizes, BN / LN layouts, FLOPs, output shapes and CPU latency.

One row per model at the given input size: parameters, fp16 checkpoint bytes, BatchNorm layers
and channels, LayerNorm layers, GFLOPs (2 per multiply-add, the published computation), the
logits shape, SegFormer's stage token grids, and the median latency of several batch-1 forward
passes with the given number of compute threads. `--json PATH` writes a JSON list of objects
instead (`--json -`: on standard output, in place of the table).
"""

from __future__ import annotations

import argparse

from skyseg_edge.arguments import (
    STDOUT,
    THREADS_HELP,
    add_json_argument,
    positive_int,
    size_type,
    write_json_output,
)

HELP = "list the segmentation models: size, BN layout, FLOPs, output shape, CPU latency"

DEFAULT_SIZE = "600x400"
DEFAULT_CLASSES = 23
DEFAULT_THREADS = 2
DEFAULT_RUNS = 5
#: Smallest side the models accept (`models.base.MIN_INPUT_SIDE`; kept here so --help stays torch-free).
MIN_SIDE = 32


#: argparse type of --size: 'WIDTHxHEIGHT' -> (height, width).
parse_size = size_type(MIN_SIDE)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--size", type=parse_size, default=parse_size(DEFAULT_SIZE), metavar="WIDTHxHEIGHT",
                        help=f"input size (default {DEFAULT_SIZE})")
    parser.add_argument("--classes", type=positive_int, default=DEFAULT_CLASSES,
                        help=f"number of classes (default {DEFAULT_CLASSES})")
    parser.add_argument("--threads", type=positive_int, default=DEFAULT_THREADS,
                        help=f"{THREADS_HELP} (default {DEFAULT_THREADS})")
    parser.add_argument("--runs", type=positive_int, default=DEFAULT_RUNS,
                        help=f"timed forward passes per model, after one warm-up (default {DEFAULT_RUNS})")
    add_json_argument(parser, "the rows (a list of objects) instead of printing the table", bare=True)


def format_table(rows: list[dict], size_hw: tuple[int, int], threads: int) -> str:
    header = (
        "model", "params", "fp16 MB", "BN layers", "BN channels", "LN layers", "GFLOPs", "logits", "stage grids",
        "latency ms",
    )
    lines = [[
        row["name"],
        f"{row['params']:,}",
        f"{row['fp16_bytes'] / 1e6:.1f}",
        str(row["bn_layers"]),
        f"{row['bn_channels']:,}",
        str(row["ln_layers"]),
        f"{row['gflops']:.1f}",
        "x".join(str(n) for n in row["output_shape"]),
        " ".join(f"{h}x{w}" for h, w in row["stage_grids"]) if row["stage_grids"] else "-",
        f"{row['latency_ms']:.1f}",
    ] for row in rows]
    widths = [max(len(cell) for cell in column) for column in zip(header, *lines)]
    render = lambda cells: "  ".join(cell.ljust(width) for cell, width in zip(cells, widths)).rstrip()  # noqa: E731
    title = f"input {size_hw[1]}x{size_hw[0]} (WxH), batch 1, {threads} threads; stage grids are HxW"
    return "\n".join([title, render(header), *(render(line) for line in lines)])


def run(args: argparse.Namespace) -> int:
    from skyseg_edge.emulation import set_compute_threads
    from skyseg_edge.models import MODEL_NAMES, describe

    set_compute_threads(args.threads)
    rows = [describe(name, args.size, args.classes, args.runs) for name in MODEL_NAMES]
    if args.json is None:
        print(format_table(rows, args.size, args.threads))
        return 0
    write_json_output(args.json, rows)
    if args.json != STDOUT:
        print(f"wrote {args.json}")
    return 0
