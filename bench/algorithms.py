"""Speed of the leader's algorithms: attention-based patch selection and fusion.

Selection: from SegFormer-B1's 8 attention maps at 600x400 (12.8 M weights) to the top-3 cells of
the 2x2 grid. Fusion: three 600x400 refinements pasted into a 1200x800 coarse map, both methods.
Median of repeated runs, for 1 and 2 torch threads. Run: `python -m bench algorithms [--quick]`
(the suite, with the JSON record) or `python -m bench.algorithms [--quick] [--json PATH]`.
Targets: selection under 5 ms, fusion under 10 ms.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from skyseg_edge.arguments import STDOUT, add_json_argument, write_json_output
from skyseg_edge.fusion import Refinement, fuse_refinements
from skyseg_edge.models import create, image_to_tensor
from skyseg_edge.selection import TOKEN_SCORES, cell_scores, top_k_cells

NAME = "algorithms"
TITLE = "Algorithms: patch selection and fusion on the leader"

LEADER_HW = (400, 600)
FUSED_HW = (800, 1200)
GRID = (2, 2)


def _median_ms(function, runs: int) -> float:
    function()
    samples = []
    for _ in range(runs):
        started = time.perf_counter()
        function()
        samples.append((time.perf_counter() - started) * 1000.0)
    return statistics.median(samples)


def _attention_maps() -> tuple[list[torch.Tensor], tuple]:
    torch.manual_seed(0)
    model = create("segformer-b1", num_classes=10)
    image = np.random.default_rng(0).integers(0, 256, (*LEADER_HW, 3), dtype=np.uint8)
    with torch.inference_mode():
        output = model(image_to_tensor(image), output_attentions=True)
    return [a[0] for a in output.attentions], output.stage_hw


def _fusion_inputs() -> tuple[np.ndarray, np.ndarray, dict[int, Refinement]]:
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 10, FUSED_HW).astype(np.int16)
    probabilities = rng.random(FUSED_HW, dtype=np.float32)
    boxes = [(0, 0, 600, 400), (600, 0, 1200, 400), (0, 400, 600, 800)]
    refinements = {
        index: Refinement(box, rng.integers(0, 10, (400, 600)).astype(np.int16), rng.random((400, 600), dtype=np.float32))
        for index, box in enumerate(boxes)
    }
    return labels, probabilities, refinements


def run(quick: bool = False) -> dict:
    runs = 10 if quick else 50
    attentions, stage_hw = _attention_maps()
    labels, probabilities, refinements = _fusion_inputs()
    results: dict = {"runs": runs, "attention_weights": int(sum(a.numel() for a in attentions)), "threads": {}}
    previous_threads = torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            row = {}
            for token_score in TOKEN_SCORES:
                row[f"selection_{token_score}_ms"] = _median_ms(
                    lambda: top_k_cells(cell_scores("attention", GRID, attentions=attentions, stage_hw=stage_hw,
                                                    token_score=token_score), 3), runs)
            for method in ("replacement", "probability"):
                row[f"fusion_{method}_ms"] = _median_ms(
                    lambda: fuse_refinements(labels, probabilities, refinements, method), runs)
            results["threads"][str(threads)] = row
    finally:
        torch.set_num_threads(previous_threads)
    return results


def measure(options) -> dict:
    """The `algorithms` suite of `python -m bench`."""
    return run(quick=options.quick)


def markdown(results: dict) -> str:
    lines = ["| step | 1 thread ms | 2 threads ms |", "| --- | ---: | ---: |"]
    for key in results["threads"]["1"]:
        one, two = results["threads"]["1"][key], results["threads"]["2"][key]
        lines.append(f"| {key.removesuffix('_ms').replace('_', ' ')} | {one:.2f} | {two:.2f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    add_json_argument(parser, "the figures too (-: only the JSON)")
    args = parser.parse_args()
    results = run(quick=args.quick)
    if args.json != STDOUT:
        print(markdown(results))
    if args.json:
        write_json_output(args.json, results)


if __name__ == "__main__":
    main()
