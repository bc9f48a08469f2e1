"""python -m bench SUITE [options]: measure the runtime; JSON, Markdown and PNG plots.

Suites: volume, latency, scaling, overhead, transport, models, algorithms, and `all` (these seven, the
runtime's, in that order); kernel (the link model against a tbf-shaped veth pair, root), calibration
(the device model against the paper), flops (rewrites the stored FLOP table), resolution,
corruptions, bn_normalisation, bn_gate (the BN gate's bound), team_size (what each follower adds,
adapted and not, on the world of districts); the fault suites chaos (process kills, stops and restarts and a
lossy link during a mission), soak (resident memory over a long mission) and fuzz (mutated
messages from an outsider on the swarm's keys). Each writes bench/results/SUITE-TIMESTAMP.json (machine, git commit, options, figures),
PNG plots beside it, its swarm runs under bench/results/runs/TIMESTAMP/, and prints Markdown
tables. Exit status 1 if a suite failed or a figure that must be exact was not.

Examples:
    python -m bench volume --quick --leader-weights L.pt --follower-weights F.pt
    python -m bench scaling --followers 1-8 --frames 5
    python -m bench latency --link ideal --link rate=6mbit,latency=5ms
    python -m bench all --quick
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from bench import (
    algorithms,
    bn_gate,
    bn_normalisation,
    calibration,
    chaos,
    compression,
    corruptions,
    flops,
    fuzz,
    kernel,
    latency,
    models,
    overhead,
    resolution,
    scaling,
    soak,
    team_size,
    transport,
    volume,
)
from bench.harness import RESULTS_DIR, BenchError, Options, run_suite

#: What `all` runs: the runtime's suites, in this order.
ALL = tuple(suite.NAME for suite in (volume, latency, scaling, overhead, transport, models, algorithms))
SUITES = {suite.NAME: suite for suite in (volume, latency, scaling, overhead, transport, models, algorithms, kernel,
                                          calibration, flops, resolution, corruptions, bn_normalisation, bn_gate,
                                          team_size, compression, chaos, soak, fuzz)}


def follower_counts(text: str) -> tuple[int, ...]:
    """'1,3,5' or '1-8' (or a mix: '1-3,5') -> follower counts."""
    counts: list[int] = []
    try:
        for part in text.split(","):
            low, dash, high = part.partition("-")
            counts += range(int(low), int(high if dash else low) + 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected follower counts such as 1,3,5 or 1-8, got {text!r}") from None
    if not counts or min(counts) < 1 or max(counts) > 8:
        raise argparse.ArgumentTypeError(f"follower counts must be 1..8, got {text!r}")
    return tuple(dict.fromkeys(counts))


def link_profile(text: str) -> str:
    """A --link profile as the swarm takes it, checked here so a typo fails before any run."""
    from skyseg_edge.emulation import parse_link_profile

    try:
        parse_link_profile(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def _integer_from(lowest: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = lowest - 1
        if value < lowest:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lowest}, got {text!r}")
        return value

    return parse


positive, non_negative = _integer_from(1), _integer_from(0)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n\n")[0],
                                epilog="\n\n".join(__doc__.split("\n\n")[1:]),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("suite", choices=[*SUITES, "all"])
    p.add_argument("--quick", action="store_true", help="few frames and rounds: each suite within ~2 minutes")
    p.add_argument("--out", type=Path, default=RESULTS_DIR, help="results folder (default: bench/results)")
    p.add_argument("--frames", type=positive, help="measured frames per mission (default: the suite's)")
    p.add_argument("--warmup-frames", type=non_negative, help="frames flown first and left out of latencies (default 1)")
    p.add_argument("--followers", type=follower_counts,
                   help="follower counts, e.g. 1,3,5 or 1-8 (default: the suite's)")
    p.add_argument("--link", dest="links", action="append", type=link_profile, metavar="PROFILE",
                   help="link profile for latency, scaling and kernel; repeat for several (default: the suite's)")
    p.add_argument("--leader-weights", default="", help="leader checkpoint (default: the shipped one)")
    p.add_argument("--follower-weights", default="", help="follower checkpoint (default: the shipped one)")
    p.add_argument("--threads", type=positive, default=2,
                   help="torch threads of the models, bn_normalisation, bn_gate and team_size suites (default 2)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    # A background job of a non-interactive shell starts with SIGINT ignored, and so would every
    # swarm it starts: Ctrl-C (or kill -INT) must stop the bench and, through it, every mission.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    options = Options(quick=args.quick, out_dir=args.out.resolve(), frames=args.frames,
                      warmup_frames=args.warmup_frames, followers=args.followers,
                      links=tuple(args.links) if args.links else None, leader_weights=args.leader_weights,
                      follower_weights=args.follower_weights, threads=args.threads)
    names = list(ALL) if args.suite == "all" else [args.suite]
    failed = []
    for name in names:
        try:
            record, text = run_suite(SUITES[name], options)
        except KeyboardInterrupt:
            print(f"interrupted during {name}", file=sys.stderr)
            return 130
        except BenchError as error:
            print(f"error: {name}: {error}", file=sys.stderr)
            failed.append(name)
            continue
        print(text)
        json_path = options.out_dir / f"{name}-{options.stamp}.json"
        print(f"\n{name}: {record['duration_s']} s; wrote {json_path}"
              + "".join(f", {plot}" for plot in record["plots"]) + "\n", flush=True)
        if record["error"]:
            print(f"error: {name}: {record['error']}", file=sys.stderr)
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
