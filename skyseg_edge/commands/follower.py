"""Run one follower UAV: wait for patch requests, refine each requested box, share BN statistics.

The follower runs until SIGINT / SIGTERM, then closes its Zenoh session and exits 0; it exits 1
if another process took its id over while it was unreachable (`Transport.displaced_by`). By default
it connects to a leader on tcp/127.0.0.1:7447 and listens on a free loopback port; every mission
option must match the leader's.
"""

from __future__ import annotations

import argparse

from skyseg_edge.arguments import CommandError, positive_int
from skyseg_edge.nodes.options import add_node_arguments, add_record_argument

HELP = "run a follower UAV process"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--id", type=positive_int, required=True, help="this follower's id (1, 2, ...)")
    parser.add_argument("--report", help="write this follower's counters here (JSON) when it stops")
    parser.add_argument("--bn-max-age", type=int, default=1,
                        help="peer BN statistics older than this many frames are dropped (default: %(default)s)")
    add_node_arguments(parser, role="follower")
    add_record_argument(parser, "this follower's messages")


def run(args: argparse.Namespace) -> int:
    import threading
    from pathlib import Path

    from skyseg_edge.nodes.lifeline import watch_lifeline
    from skyseg_edge.nodes.options import check_node_arguments

    check_node_arguments(args, "follower")
    stop = threading.Event()
    watch_lifeline(stop)

    from skyseg_edge.nodes.admission import payload_limits
    from skyseg_edge.nodes.follower import FollowerNode
    from skyseg_edge.nodes.runtime import load_weights, node_context, node_radio, open_recorder, open_transport
    from skyseg_edge.pipeline import FollowerModel
    from skyseg_edge.transport import stop_on_signals
    from skyseg_edge.transport.keys import node_name

    name = node_name("follower", args.id)
    radio = node_radio(args, name)
    # The transport opens and claims the id before the models load: a duplicate fails at once.
    with open_recorder(args, name) as recorder, stop_on_signals(stop=stop), \
            open_transport(args, "follower", args.id, radio, recorder) as transport:
        context = node_context(args, radio)
        weights = load_weights(context.config.follower_weights, "follower", context.config.dataset)
        model = FollowerModel(weights, adapt=context.config.adapt,
                              bn_aggregation=context.config.bn_aggregation, device=args.torch_device)
        transport.limit_payloads(payload_limits(context.world, model.bn.layout.total_channels if model.bn else None,
                                                  wire=context.config.wire))
        node = FollowerNode(args.id, context.world, model, transport, context.clock,
                            config=context.config, peer_wait_ms=args.peer_wait_ms, max_age_frames=args.bn_max_age)
        try:
            node.run(stop)
        finally:
            if args.report:
                node.write_report(Path(args.report))
    if node.displaced is not None:
        raise CommandError(node.displaced)
    return 0
