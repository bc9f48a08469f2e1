"""Write a mission's report: one self-contained HTML page (no network needed to view it).

The summary, per-stage latency on both clocks, bytes per link, the frame gallery with the class
legend and each follower's cells (degraded frames marked), and the evaluation and bench results
found in the folder. Charts need matplotlib (pip install 'skyseg-edge[report]'); without it the
page has the tables.

Example: skyseg-edge report runs/demo   (writes runs/demo/report.html)
"""

from __future__ import annotations

import argparse

HELP = "write a mission folder's report as one HTML page"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", help="a mission's output folder (--out of swarm or leader)")
    parser.add_argument("--output", metavar="FILE", help="where to write the page (default: RUN_DIR/report.html)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from skyseg_edge.arguments import UsageError
    from skyseg_edge.atomic import write_text_atomic
    from skyseg_edge.nodes.options import check_writable_folder
    from skyseg_edge.report.page import ReportError, build_report

    output = Path(args.output) if args.output else Path(args.run_dir) / "report.html"
    check_writable_folder("--output", output.parent)
    try:
        page = build_report(args.run_dir)
    except ReportError as error:
        raise UsageError("RUN_DIR", str(error)) from None
    output.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(output, page)
    print(f"wrote {output} ({len(page.encode()) / 1e6:.1f} MB)")
    return 0
