"""A Transport in its own process, for the multi-process transport tests.

    python tests/transport_peer.py idle --role follower --id 3 --listen PORT [--connect PORT ...] [--claim-s S]
    python tests/transport_peer.py send --id 2 --listen PORT --connect PORT --to 1 \
        --results 20 --bnstats 20 --hw 400,600 --channels 17872 [--gossip off] [--wait-s 10]

`idle` announces the node (after `Transport.claim(S)` with `--claim-s`: `TAKEN <why>` and exit 3
if another process holds the id) and waits for SIGINT/SIGTERM. `send` waits for the receivers'
subscriptions (printing `NO-SUBSCRIBER <key>` and sending nothing if none appears), sends,
prints `SENT <counters JSON>`, and keeps its session open until its stdin closes (closing
earlier could cut off queued messages). Both print `READY` once
announced and `CLOSED` after the session closed; every session listens and connects on
127.0.0.1 only, with multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from skyseg_edge.protocol import BnStats, RefinementResult
from skyseg_edge.transport import NodeIdTaken, Transport, ZenohSettings, loopback_endpoint, stop_on_signals
from skyseg_edge.transport import keys

SWARM = "skyseg-test"
FINGERPRINT = "test-layout"


def say(*words: object) -> None:
    print(*words, flush=True)


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    parser.add_argument("action", choices=("idle", "send"))
    parser.add_argument("--role", default=keys.FOLLOWER, choices=keys.ROLES)
    parser.add_argument("--id", type=int, required=True)
    parser.add_argument("--listen", type=int, required=True)
    parser.add_argument("--connect", type=int, nargs="*", default=[])
    parser.add_argument("--to", type=int, default=1, help="receiving follower of the BN stats")
    parser.add_argument("--results", type=int, default=0)
    parser.add_argument("--bnstats", type=int, default=0)
    parser.add_argument("--hw", default="400,600", help="result height,width")
    parser.add_argument("--channels", type=int, default=17_872)
    parser.add_argument("--gossip", default="on", choices=("on", "off"))
    parser.add_argument("--wait-s", type=float, default=10.0, help="how long to wait for subscribers")
    parser.add_argument("--claim-s", type=float, help="claim the id for this long before announcing")
    return parser.parse_args(argv)


def send(transport: Transport, args: argparse.Namespace) -> None:
    keys_to_match = []
    if args.results:
        keys_to_match.append(keys.result_key(SWARM, args.id))
    if args.bnstats:
        keys_to_match.append(keys.bnstats_key(SWARM, args.to, args.id))
    for key in keys_to_match:
        if not transport.wait_for_subscribers(key, args.wait_s):
            say("NO-SUBSCRIBER", key)
            return
    hw = tuple(int(n) for n in args.hw.split(","))
    rng = np.random.default_rng(args.id)
    for frame_id in range(max(args.results, args.bnstats)):
        if frame_id < args.results:
            result = RefinementResult(
                frame_id=frame_id,
                follower_id=args.id,
                patch=(0, 0),
                labels=rng.integers(0, 23, hw).astype(np.int16),
                probabilities=rng.random(hw, dtype=np.float32),
                timings_ms={"inference_wall_ms": 1.0},
            )
            transport.send_result(result, sent_device_ms=float(frame_id))
        if frame_id < args.bnstats:
            stats = BnStats(
                frame_id=frame_id,
                sender_id=args.id,
                layout_fingerprint=FINGERPRINT,
                means=rng.normal(size=args.channels).astype(np.float16),
                variances=rng.random(args.channels).astype(np.float16),
            )
            transport.send_bnstats(args.to, stats)
    say("SENT", json.dumps(transport.counters.snapshot()))
    sys.stdin.read()


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    settings = ZenohSettings(
        listen=[loopback_endpoint(args.listen)],
        connect=[loopback_endpoint(port) for port in args.connect],
        gossip=args.gossip == "on",
    )
    with stop_on_signals() as stop, Transport(settings, swarm=SWARM, role=args.role, node_id=args.id) as transport:
        if args.claim_s is not None:
            try:
                transport.claim(args.claim_s)
            except NodeIdTaken as error:
                say("TAKEN", error)
                return 3
        transport.announce()
        say("READY")
        if args.action == "send":
            send(transport, args)
        else:
            stop.wait()
    say("CLOSED")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
