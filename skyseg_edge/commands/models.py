"""List the segmentation models with their sizes, BN / LN layouts, FLOPs, output shapes and CPU latency.

One row per model at the given input size: parameters, fp16 checkpoint bytes, BatchNorm layers
and channels, LayerNorm layers, GFLOPs (2 per multiply-add, the published computation), the
logits shape, SegFormer's stage token grids, and the median latency of several batch-1 forward
passes with the given number of compute threads. `--json PATH` writes a JSON list of objects
instead (`--json -`: on standard output, in place of the table).

`skyseg-edge models import HF_DIR --output FILE` turns a transformers SegFormer checkpoint folder
(save_pretrained layout: config.json and model.safetensors) into a project checkpoint that
`--leader-weights` (or, for a follower SegFormer, `--follower-weights`) flies: the weights as
they are, the class names of the config's id2label, and the LayerNorm source statistics that
adaptation starts from, taken over the first --stats-views views of a stated data set split
(--dataset, --split, --views leader|follower: the camera of the role that flies it).

`skyseg-edge models calibrate WEIGHTS --views leader|follower --output FILE` fits the checkpoint's
confidence temperature on the validation split (`training.calibration`: the temperature of least
negative log-likelihood on the first --scenes scenes' views of the role that flies it) and writes
the checkpoint with it; probability fusion then compares calibrated confidences. The weights and
statistics stay as they are.

Examples:
  skyseg-edge models --runs 7
  skyseg-edge models import ~/models/segformer-b1-sdd --output sdd-leader.pt --dataset sdd:~/data/sdd
  skyseg-edge models calibrate skyseg_edge/weights/leader-segformer-b1.pt --views leader --output leader.pt
"""

from __future__ import annotations

import argparse

from skyseg_edge.arguments import (
    DATASET_HELP,
    STDOUT,
    THREADS_HELP,
    UsageError,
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
#: `models import --stats-views` default: training's (`training.imports.DEFAULT_STATS_VIEWS`;
#: kept here so --help stays torch-free).
DEFAULT_STATS_VIEWS = 64
IMPORT_DESCRIPTION = (
    "Turn a transformers SegformerForSemanticSegmentation folder (save_pretrained layout) into a project "
    "checkpoint: its weights, the class names of its id2label, and the LayerNorm source statistics over the "
    "first --stats-views views of --dataset's --split, seen by the --views camera. Nothing is downloaded."
)
CALIBRATE_DESCRIPTION = (
    "Fit a checkpoint's confidence temperature on validation views of the role that flies it (clean, unadapted: "
    "the temperature of least negative log-likelihood) and write the checkpoint with it. Never on the test split."
)
#: `models calibrate --scenes` default (`training.calibration.DEFAULT_CALIBRATION_SCENES`; kept
#: here so --help stays torch-free).
DEFAULT_CALIBRATION_SCENES = 16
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
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    imports = actions.add_parser("import", help="make a transformers SegFormer checkpoint folder a project checkpoint",
                                 description=IMPORT_DESCRIPTION)
    imports.add_argument("hf_dir", metavar="HF_DIR", help="folder written by save_pretrained (config.json, "
                         "model.safetensors or pytorch_model.bin)")
    imports.add_argument("--output", metavar="FILE", required=True, help="the project checkpoint to write")
    imports.add_argument("--dataset", default="synthetic",
                         help=f"data set of the images the source statistics are taken over: {DATASET_HELP} "
                              "(default: %(default)s)")
    imports.add_argument("--split", default="train", choices=("train", "val", "test"),
                         help="its split (default: %(default)s)")
    imports.add_argument("--views", default="leader", choices=("leader", "follower"),
                         help="whose camera sees them: the role that will fly the checkpoint (default: %(default)s)")
    calibrates = actions.add_parser("calibrate", help="fit a checkpoint's confidence temperature on the validation "
                                    "split", description=CALIBRATE_DESCRIPTION)
    calibrates.add_argument("weights", metavar="WEIGHTS", help="the checkpoint to calibrate")
    calibrates.add_argument("--output", metavar="FILE", required=True, help="the calibrated checkpoint to write")
    calibrates.add_argument("--views", required=True, choices=("leader", "follower"),
                            help="whose camera sees the calibration views: the role that flies the checkpoint")
    calibrates.add_argument("--dataset", default="synthetic", help=f"{DATASET_HELP} (default: %(default)s)")
    calibrates.add_argument("--split", default="val", choices=("train", "val"),
                            help="the split the temperature is fitted on (default: %(default)s; never test)")
    calibrates.add_argument("--scenes", type=positive_int, default=DEFAULT_CALIBRATION_SCENES,
                            help="the split's first scenes whose views calibrate (default: %(default)s)")
    calibrates.add_argument("--threads", type=positive_int, default=DEFAULT_THREADS,
                            help=f"{THREADS_HELP} (default {DEFAULT_THREADS})")
    imports.add_argument("--stats-views", type=positive_int, default=DEFAULT_STATS_VIEWS,
                         help="views the statistics are averaged over, the split's first (default: %(default)s, "
                              "as training)")
    imports.add_argument("--threads", type=positive_int, default=DEFAULT_THREADS,
                         help=f"{THREADS_HELP} (default {DEFAULT_THREADS})")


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


def _prepared(args: argparse.Namespace):
    """The checks `import` and `calibrate` share: --output names a file, --dataset's --split
    opens; then the compute threads are set. Returns the --output path."""
    from pathlib import Path

    from skyseg_edge.data import DatasetError, open_dataset
    from skyseg_edge.emulation import set_compute_threads

    output = Path(args.output).expanduser()
    if output.is_dir():
        raise UsageError("--output", f"{output} is a folder; name the checkpoint file")
    try:
        open_dataset(args.dataset, args.split)
    except DatasetError as error:
        raise UsageError("--dataset", str(error)) from None
    set_compute_threads(args.threads)
    return output


def run_import(args: argparse.Namespace) -> int:
    import shlex
    import sys
    from pathlib import Path

    from skyseg_edge.data import DatasetError
    from skyseg_edge.models.pretrained import PretrainedError
    from skyseg_edge.training.imports import import_hf_segformer

    hf_dir = Path(args.hf_dir).expanduser()
    if not hf_dir.is_dir():
        raise UsageError("HF_DIR", f"{hf_dir} is not a folder")
    output = _prepared(args)
    command = "skyseg-edge " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    try:
        record = import_hf_segformer(hf_dir, output, dataset=args.dataset, split=args.split, views=args.views,
                                     count=args.stats_views, command=command)
    except PretrainedError as error:
        raise UsageError("HF_DIR", str(error)) from None
    except (DatasetError, ValueError) as error:
        raise UsageError("--dataset", str(error)) from None
    stats = record["norm_stats_from"]
    print(f"wrote {output}: {record['model']}, source statistics over {stats['images']} {stats['views']} views "
          f"of the {stats['split']} split of {stats['dataset']}")
    return 0


def run_calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from skyseg_edge.data import DatasetError
    from skyseg_edge.training.calibration import calibrate_checkpoint

    weights = Path(args.weights).expanduser()
    if not weights.is_file():
        raise UsageError("WEIGHTS", f"no checkpoint at {weights}")
    output = _prepared(args)
    try:
        found = calibrate_checkpoint(weights, output, kind=args.views, dataset=args.dataset, split=args.split,
                                     scenes=args.scenes)
    except (DatasetError, ValueError) as error:
        raise UsageError("WEIGHTS", str(error)) from None
    print(f"wrote {output}: temperature {found.temperature:.3f} over {found.views} {args.views} views "
          f"({found.pixels:,} pixels) of the {args.split} split; NLL {found.nll_before:.4f} -> {found.nll_after:.4f} nats")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.action == "import":
        return run_import(args)
    if args.action == "calibrate":
        return run_calibrate(args)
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
