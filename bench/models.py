"""Our models: latency and FLOPs at the paper's sizes, and against transformers' SegFormer.

    python -m bench models [--quick] [--threads 2]      the suite: both parts
    python -m bench.models [--quick] [--threads 2]      the comparison with transformers only

At the paper's sizes: one `skyseg-edge models` row (`models.describe`: parameters, fp16
file, BN layout, GFLOPs, median CPU latency of batch-1 passes) for each model and input size of
the paper's TX2 latency figures, next to that figure and the TX2 device model's prediction.

Against transformers:
SegFormer-B1 at 600x400, batch 1, random weights shared by both implementations (ours loads the
`model.safetensors` that transformers' `save_pretrained` writes). The variants run interleaved,
one pass of each per round, so that load changes on the machine hit all of them alike; each
figure is the median over the rounds. Variants:
- `hf_sdpa`: transformers, its default attention (fused sdpa), no attention maps;
- `hf_eager_attn`: transformers, eager attention, returning the attention maps;
- `ours`: our SegFormer-B1 without attention maps (fused sdpa);
- `ours_attn`: our SegFormer-B1 returning the attention maps of every block;
- `deeplab`: our DeepLabv3+ / MobileNetV2.
transformers is needed here only (the suite skips this part without it); the package itself
never imports it.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import tempfile
import time

from bench.harness import Options, machine_info, machine_line, markdown_table

NAME = "models"
TITLE = "Models: latency and FLOPs at the paper's sizes"

#: Input of the leader's SegFormer-B1 in the SkySeg paper: 600x400 (WxH).
SIZE_HW = (400, 600)
NUM_CLASSES = 23
ROUNDS = 11
QUICK_ROUNDS = 3
SEED = 0
#: Timed passes per model and size for the paper-size rows (after one warm-up pass).
RUNS, QUICK_RUNS = 5, 2
#: Models of the full run without a TX2 figure in the paper (their fp16 sizes are in it).
EXTRA_MODELS_600X400 = ("segformer-b0", "segformer-b2")


def build_models(threads: int) -> dict:
    """The callables to time, each running one batch-1 forward pass."""
    import torch
    from safetensors.torch import load_file
    from transformers import SegformerConfig, SegformerForSemanticSegmentation
    from transformers.utils import logging as hf_logging

    from skyseg_edge.models import create

    hf_logging.disable_progress_bar()
    torch.set_num_threads(threads)
    torch.manual_seed(SEED)
    # SegFormer-B1 (SegFormer paper, Table 6), as `models.segformer.SEGFORMER_CONFIGS["segformer-b1"]`.
    hf_config = dict(
        num_labels=NUM_CLASSES, hidden_sizes=[64, 128, 320, 512], depths=[2, 2, 2, 2], decoder_hidden_size=256
    )
    hf_sdpa = SegformerForSemanticSegmentation(SegformerConfig(**hf_config, attn_implementation="sdpa")).eval()
    hf_eager = SegformerForSemanticSegmentation(SegformerConfig(**hf_config, attn_implementation="eager")).eval()
    hf_eager.load_state_dict(hf_sdpa.state_dict())
    ours = create("segformer-b1", NUM_CLASSES)
    with tempfile.TemporaryDirectory() as directory:
        hf_sdpa.save_pretrained(directory)
        ours.load_state_dict(load_file(os.path.join(directory, "model.safetensors")), strict=True)
    deeplab = create("deeplabv3plus-mobilenetv2", NUM_CLASSES)
    pixel_values = torch.randn((1, 3, *SIZE_HW), generator=torch.Generator().manual_seed(SEED))
    return {
        "hf_sdpa": lambda: hf_sdpa(pixel_values),
        "hf_eager_attn": lambda: hf_eager(pixel_values, output_attentions=True),
        "ours": lambda: ours(pixel_values),
        "ours_attn": lambda: ours(pixel_values, output_attentions=True),
        "deeplab": lambda: deeplab(pixel_values),
    }


def comparison_machine(threads: int) -> dict:
    import transformers

    return {**machine_info(), "torch_threads": threads, "transformers": transformers.__version__}


def run(quick: bool = False, threads: int = 2) -> dict:
    """Time the variants interleaved and return the medians, the ratios and the machine."""
    import torch

    variants = build_models(threads)
    rounds = QUICK_ROUNDS if quick else ROUNDS
    samples_ms: dict[str, list[float]] = {name: [] for name in variants}
    with torch.inference_mode():
        for forward in variants.values():
            forward()
        for _ in range(rounds):
            for name, forward in variants.items():
                start = time.perf_counter()
                forward()
                samples_ms[name].append((time.perf_counter() - start) * 1000.0)
    median_ms = {name: statistics.median(samples) for name, samples in samples_ms.items()}
    return {
        "size_hw": list(SIZE_HW),
        "batch": 1,
        "num_classes": NUM_CLASSES,
        "rounds": rounds,
        "latency_ms": {name: round(value, 1) for name, value in median_ms.items()},
        "samples_ms": {name: [round(value, 1) for value in samples] for name, samples in samples_ms.items()},
        "ours_vs_hf": round(median_ms["ours"] / median_ms["hf_sdpa"], 3),
        "ours_attn_vs_hf_eager_attn": round(median_ms["ours_attn"] / median_ms["hf_eager_attn"], 3),
        "attention_maps_overhead": round(median_ms["ours_attn"] / median_ms["ours"] - 1.0, 3),
        "machine": comparison_machine(threads),
    }


def comparison_markdown(result: dict) -> str:
    latency = result["latency_ms"]
    height, width = result["size_hw"]
    rows = [
        ("transformers SegFormer-B1, sdpa", latency["hf_sdpa"]),
        ("transformers SegFormer-B1, eager + attention maps", latency["hf_eager_attn"]),
        ("ours SegFormer-B1", latency["ours"]),
        ("ours SegFormer-B1 + attention maps", latency["ours_attn"]),
        ("ours DeepLabv3+ / MobileNetV2", latency["deeplab"]),
    ]
    machine = result["machine"]
    lines = [
        f"{width}x{height}, batch 1, {machine['torch_threads']} threads, "
        f"median of {result['rounds']} interleaved rounds "
        f"(torch {machine['torch']}, transformers {machine['transformers']}, {machine['cpu']})",
        "",
        "| model | latency ms |",
        "| --- | ---: |",
        *(f"| {name} | {value:.1f} |" for name, value in rows),
        "",
        f"- ours / transformers (no attention maps): {result['ours_vs_hf']:.3f}",
        f"- ours / transformers (with attention maps): {result['ours_attn_vs_hf_eager_attn']:.3f}",
        f"- cost of returning attention maps: {result['attention_maps_overhead'] * 100:+.1f}%",
    ]
    return "\n".join(lines)


def paper_sizes(quick: bool, threads: int) -> list[dict]:
    """A `skyseg-edge models` row for every model and size of the paper's TX2 latency figures
    (quick: the 600x400 ones), with the paper's figure and the tx2-maxn model's."""
    import torch

    from skyseg_edge.models import describe
    from skyseg_edge.emulation import get_device_profile
    from skyseg_edge.emulation.device import PAPER_TX2_LATENCIES, SDD_INPUT_HW

    torch.set_num_threads(threads)
    device = get_device_profile("tx2-maxn")
    points = [(p.model_name, p.input_hw, p.label, p.latency_ms) for p in PAPER_TX2_LATENCIES
              if not quick or p.input_hw == SDD_INPUT_HW]
    if not quick:
        points += [(name, SDD_INPUT_HW, None, None) for name in EXTRA_MODELS_600X400]
    rows = []
    for model_name, size_hw, label, paper_ms in points:
        row = describe(model_name, size_hw, NUM_CLASSES, QUICK_RUNS if quick else RUNS)
        rows.append({**row, "size_hw": list(size_hw), "paper_figure": label, "tx2_paper_ms": paper_ms,
                     "tx2_model_ms": round(device.inference_ms(model_name, size_hw, wall_ms=0.0), 1)})
    return rows


def measure(options: Options) -> dict:
    """The `models` suite of `python -m bench`."""
    has_transformers = importlib.util.find_spec("transformers") is not None
    return {
        "quick": options.quick,
        "threads": options.threads,
        "runs": QUICK_RUNS if options.quick else RUNS,
        "paper_sizes": paper_sizes(options.quick, options.threads),
        "transformers": run(quick=options.quick, threads=options.threads) if has_transformers else None,
    }


def markdown(result: dict) -> str:
    rows = []
    for row in result["paper_sizes"]:
        height, width = row["size_hw"]
        rows.append([row["name"], f"{width}x{height}", f"{row['params']:,}", f"{row['fp16_bytes'] / 1e6:.1f}",
                     f"{row['gflops']:.2f}", f"{row['latency_ms']:.1f}",
                     "-" if row["tx2_paper_ms"] is None else f"{row['tx2_paper_ms']:.1f}",
                     f"{row['tx2_model_ms']:.1f}", row["paper_figure"] or "-"])
    parts = [
        f"Batch 1, {result['threads']} torch threads, median of {result['runs']} passes after a warm-up, "
        f"{NUM_CLASSES} classes; TX2 model: the tx2-maxn device profile.",
        markdown_table(["model", "input", "params", "fp16 MB", "GFLOPs", "CPU ms", "TX2 paper ms", "TX2 model ms",
                        "paper figure"], rows, right={2, 3, 4, 5, 6, 7}),
    ]
    if result["transformers"] is None:
        parts.append("transformers is not installed: no comparison with its SegFormer.")
    else:
        parts.append(comparison_markdown(result["transformers"]))
    return "\n\n".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.models", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_ROUNDS} rounds instead of {ROUNDS}")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    args = parser.parse_args()
    result = run(quick=args.quick, threads=args.threads)
    print(machine_line(result["machine"]) + "\n\n" + comparison_markdown(result))


if __name__ == "__main__":
    main()
