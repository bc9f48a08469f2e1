"""Run the leader UAV: segment the wide view, send patch requests, fuse the refinements.

The leader waits for --followers followers (at most --wait-s), flies --frames frames, writes
DIR/frames.jsonl, DIR/summary.json and a picture per frame under DIR/frames/, and exits 0. By
default it listens on tcp/127.0.0.1:7447; every mission option must match the followers'.
"""

from __future__ import annotations

import argparse

from skyseg_edge.arguments import add_mission_size_arguments
from skyseg_edge.nodes.options import add_node_arguments, add_record_argument, add_web_argument

HELP = "run the leader UAV process"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_size_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_node_arguments(parser, role="leader")
    add_record_argument(parser, "the leader's messages and its frames (viewer channels)")
    add_web_argument(parser)


def run(args: argparse.Namespace) -> int:
    import threading
    from pathlib import Path

    from skyseg_edge.nodes.lifeline import watch_lifeline
    from skyseg_edge.nodes.options import check_node_arguments

    check_node_arguments(args, "leader")
    stop = threading.Event()
    node = None

    def last_words() -> None:  # the launcher is gone and this process did not stop in time
        if node is not None:
            node.write_status("failed", "the launcher is gone")

    watch_lifeline(stop, on_exit=last_words)

    from skyseg_edge.atomic import write_json_atomic
    from skyseg_edge.nodes.admission import payload_limits
    from skyseg_edge.nodes.bn_hub import BnHub
    from skyseg_edge.nodes.leader import LeaderNode
    from skyseg_edge.nodes.records import FRAME_LOG, summarise, with_follower_bytes, write_frame_log
    from skyseg_edge.nodes.runtime import (load_weights, node_context, node_radio, open_live_view, open_recorder,
                                           open_transport)
    from skyseg_edge.transport.keys import node_name
    from skyseg_edge.pipeline import LeaderModel
    from skyseg_edge.transport import stop_on_signals

    out_dir = Path(args.out)
    radio = node_radio(args, "leader")
    # The live view serves until the leader's final state is in it (after the summary): it is
    # opened first and closed last.
    with open_live_view(args) as live:
        # The transport opens (its port) and claims the leader's id before the models load; the
        # recording is closed (its index written) after the transport.
        with open_recorder(args, "leader") as recorder, stop_on_signals(stop=stop), \
                open_transport(args, "leader", 0, radio, recorder) as transport:
            context = node_context(args, radio)
            weights = load_weights(context.config.leader_weights, "leader", context.config.dataset)
            model = LeaderModel(weights, adapt=context.config.adapt, device=args.torch_device)
            bn_hub = BnHub.of_mission(transport, context.config, wait_s=args.peer_wait_ms / 1000.0)
            transport.limit_payloads(payload_limits(context.world, bn_channels=bn_hub and bn_hub.bn_check["bn_channels"],
                                                    wire=context.config.wire))
            node = LeaderNode(context.world, model, transport, context.clock, config=context.config,
                              frames=args.frames, deadline_ms=args.deadline_ms,
                              out_dir=out_dir, pictures=not args.no_pictures, show_progress=not args.quiet,
                              recorder=recorder, live=live, bn_hub=bn_hub, pipeline=args.pipeline)
            try:
                records = node.run(stop, args.wait_s)
                follower_reports = node.follower_reports(stop)
            except BaseException as error:
                node.write_status("failed", f"{type(error).__name__}: {error}")
                raise
            report = {
                "node": "leader",
                "followers": args.followers,
                "class_names": list(context.world.class_names),
                "fused_hw": list(context.world.setup.fused_hw),
                "confusion": node.confusion.tolist(),
                "config": {**vars(context.config), "device": context.emulation.device.name,
                           "link": context.emulation.link.name, "pace": str(context.emulation.pace),
                           "secure": transport.secure, "pipeline": args.pipeline},
                **transport.counters.snapshot(),
            }
        try:
            write_json_atomic(out_dir / "leader.json", report)
            reports = [follower_reports[i] for i in sorted(follower_reports)]
            records = with_follower_bytes(records, reports)
            write_frame_log(out_dir / FRAME_LOG, records)
            reported = [r["node"] for r in reports]
            summary = summarise(records, followers=args.followers, leader_counters=report, follower_counters=reports,
                                confusion=node.confusion, class_names=context.world.class_names,
                                fused_hw=context.world.setup.fused_hw, throughput=node.throughput(),
                                extra={"config": report["config"], "follower_reports": reported,
                                       "followers_unreported": [node_name("follower", i)
                                                                for i in context.config.follower_ids
                                                                if node_name("follower", i) not in reported]})
            write_json_atomic(out_dir / "summary.json", summary, indent=2)
        except BaseException as error:
            node.write_status("failed", f"{type(error).__name__}: {error}")
            raise
        if len(records) < args.frames:
            node.write_status("failed", f"stopped after {len(records)} of {args.frames} frames")
        else:
            node.write_status("done")
    return 0
