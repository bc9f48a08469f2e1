"""Fly a mission with a local swarm: the leader and N followers as processes on this machine.

Every UAV is its own process talking peer to peer over Zenoh on loopback (the embedded default:
no router). The launcher spreads the processes over the cores, waits until all are alive, shows
a progress bar, and writes DIR/frames.jsonl (one record per frame), DIR/summary.json, a picture
per frame in DIR/frames/ and each process's log in DIR/logs/. Ctrl-C (or SIGTERM, SIGHUP) stops
every process within about 2 s; no process outlives the launcher, even if it is killed.

Example: skyseg-edge swarm --followers 3 --frames 20 --out runs/demo --corruption fog
"""

from __future__ import annotations

import argparse

from skyseg_edge.arguments import add_mission_size_arguments
from skyseg_edge.nodes.options import add_node_arguments, add_record_argument, add_web_argument

HELP = "fly a mission with a local swarm (leader + followers as processes)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_size_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--insecure", action="store_true",
                        help="plain TCP between the UAVs (default: mutual TLS, with a fresh CA and identities "
                             "issued in OUT/certs for the run; docs/security.md)")
    add_node_arguments(parser, zenoh=False)
    add_record_argument(parser, "the leader's side (with viewer channels), and each follower's side to "
                                "FILE-follower-N.mcap beside it")
    add_web_argument(parser)


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import sys
    from pathlib import Path

    from skyseg_edge.arguments import log_level
    from skyseg_edge.config import mission_config_from_args
    from skyseg_edge.emulation import Pace
    from skyseg_edge.nodes.interrupts import StopSignals
    from skyseg_edge.nodes.options import check_node_arguments
    from skyseg_edge.nodes.swarm import SwarmPlan, format_summary, run_swarm
    from skyseg_edge.progress import Progress
    from skyseg_edge.world import mission_world

    check_node_arguments(args, "swarm")
    config = mission_config_from_args(args)
    out_dir = Path(args.out)
    if not config.scene_cache:
        config = dataclasses.replace(config, scene_cache=str(out_dir / "scenes"))
    world = mission_world(config)
    frames = range(config.first_scene, config.first_scene + args.frames)
    shared = [*config.to_args(), "--torch-device", args.torch_device, "--board", args.board.name,
              "--link", args.link.name, "--link-seed", str(args.link_seed), "--pace", str(args.pace),
              "--deadline-ms", str(args.deadline_ms), "--peer-wait-ms", str(args.peer_wait_ms),
              "--log-level", log_level(args)]  # the children log as the launcher does
    leader_args = ["--wait-s", str(args.wait_s)] + (["--no-pictures"] if args.no_pictures else [])
    leader_args += ["--record", args.record] if args.record else []
    leader_args += ["--web", args.web] if args.web else []
    leader_args += ["--pipeline"] if args.pipeline else []
    plan = SwarmPlan(followers=args.followers, frames=args.frames, out_dir=out_dir, shared_args=shared,
                     leader_args=leader_args, follower_args=[], cores=args.cores or None, threads=args.threads,
                     record=args.record,
                     realtime=args.pace is Pace.REALTIME, secure=not args.insecure, swarm=config.swarm)
    with StopSignals() as signals:  # from here on SIGINT, SIGTERM and SIGHUP stop the swarm cleanly
        with Progress(len(frames), "preparing scenes", enabled=not args.quiet) as bar:
            for index in frames:
                world.prepare([index])
                bar.update(1)
        outcome = run_swarm(plan, show_progress=not args.quiet, signals=signals)
    if outcome.summary is None:
        if outcome.code == 1:
            print(f"error: {outcome.reason}; logs in {out_dir / 'logs'}", file=sys.stderr)
        else:
            print(f"{outcome.reason}; logs in {out_dir / 'logs'}", file=sys.stderr)
        return outcome.code
    print(format_summary(outcome.summary))
    print(f"\nwrote {out_dir / 'frames.jsonl'}, {out_dir / 'summary.json'} and {out_dir / 'frames'}/")
    return 0
