"""Run one follower UAV: wait for patch requests, refine each requested box, share BN statistics.

The follower runs until SIGINT / SIGTERM, then closes its Zenoh session and exits 0. By default
it connects to a leader on tcp/127.0.0.1:7447 and listens on a free loopback port; every mission
option must match the leader's.
"""

from __future__ import annotations

import argparse

from skyseg_edge.nodes.options import add_node_arguments

HELP = "run a follower UAV process"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--id", type=int, required=True, help="this follower's id (1, 2, ...)")
    parser.add_argument("--report", help="write this follower's counters here (JSON) when it stops")
    parser.add_argument("--bn-max-age", type=int, default=1,
                        help="peer BN statistics older than this many frames are dropped (default: %(default)s)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every event")
    add_node_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from skyseg_edge.emulation import Pace
    from skyseg_edge.models import load_checkpoint
    from skyseg_edge.nodes.admission import payload_limits
    from skyseg_edge.nodes.follower import FollowerNode
    from skyseg_edge.nodes.runtime import CLAIM_WAIT_S, configure_logging, node_context, node_radio, weights_path
    from skyseg_edge.pipeline import FollowerModel
    from skyseg_edge.transport import Transport, stop_on_signals
    from skyseg_edge.transport.options import zenoh_settings
    from skyseg_edge.transport.keys import node_name

    if not 1 <= args.id <= args.followers:
        raise SystemExit(f"error: --id {args.id} is not a follower of this swarm: ids are 1..{args.followers} "
                         f"(--followers)")
    configure_logging(args.verbose)
    name = node_name("follower", args.id)
    radio = node_radio(args, name)
    with stop_on_signals() as stop, Transport(zenoh_settings(args, "follower"), swarm=args.swarm, role="follower",
                                              node_id=args.id, radio=radio, followers=args.followers,
                                              realtime=args.pace is Pace.REALTIME) as transport:
        transport.claim(CLAIM_WAIT_S)  # before the models load: a duplicate id fails at once
        context = node_context(args, radio)
        checkpoint = load_checkpoint(weights_path(context.config.follower_weights, "follower"))
        model = FollowerModel(checkpoint, adapt=context.config.adapt)
        bn_channels = model.bn.layout.total_channels if model.bn is not None else None
        transport.limit_payloads(payload_limits(context.world, bn_channels))
        node = FollowerNode(args.id, context.world, model, transport, context.clock,
                            config=context.config, peer_wait_ms=args.peer_wait_ms,
                            max_age_frames=args.bn_max_age)
        try:
            node.run(stop)
        finally:
            if args.report:
                node.write_report(Path(args.report))
    return 0
