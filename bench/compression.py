"""Result bytes on the wire by the kernel's counters: the paper and the compact result wire, each
with and without Zenoh's own transport compression (`transport/unicast/compression/enabled` on
both ends).

    python -m bench compression [--quick]      # 3 real results (--quick: 1), each sent 10 times
                                               # per variant (--quick: 3)

Needs root: the measurement runs in a new network namespace (`unshare --net`), whose loopback
carries nothing but this bench's traffic, so the loopback's transmitted bytes (`/proc/net/dev`)
are exactly what the two Zenoh sessions (the project's configuration, on tcp/127.0.0.1) put on
the link: payloads, Zenoh framing, TCP/IP headers and the acknowledgements back. The results are
real follower outputs (the bench's `--follower-weights`, by default the shipped checkpoint, on
the first cells of the synthetic test split's first scene, 600x400), encoded as a follower sends
them; each put is BLOCK and the counter is read once every sample has arrived.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from bench.harness import BenchError, Options, markdown_table
from skyseg_edge.protocol import COMPACT_WIRE, PAPER_WIRE, encode

NAME = "compression"
TITLE = "Result bytes on the link: the compact wire against Zenoh's transport compression"

RESULTS, QUICK_RESULTS = 3, 1
REPEATS, QUICK_REPEATS = 10, 3
#: Per network namespace (sysfs would show the namespace that mounted it).
NET_DEV = Path("/proc/net/dev")
COMPRESSION_KEY = "transport/unicast/compression/enabled"
_KEY = "skyseg/result/1"
_PORT = 47611
_TIMEOUT_S = 60.0


def loopback_tx_bytes() -> int:
    """The loopback's transmitted bytes in this process's network namespace."""
    for line in NET_DEV.read_text().splitlines():
        name, _, counters = line.partition(":")
        if name.strip() == "lo":
            return int(counters.split()[8])
    raise RuntimeError(f"no loopback in {NET_DEV}")


def _sessions(compression: bool):
    import zenoh

    from skyseg_edge.transport import ZenohSettings, loopback_endpoint

    def config(listen: list[str], connect: list[str]) -> zenoh.Config:
        built = ZenohSettings(listen=listen, connect=connect).to_zenoh_config()
        built.insert_json5(COMPRESSION_KEY, json.dumps(compression))
        return built

    receiver = zenoh.open(config([loopback_endpoint(_PORT)], []))
    sender = zenoh.open(config([loopback_endpoint(_PORT + 1)], [loopback_endpoint(_PORT)]))
    return zenoh, receiver, sender


def wire_bytes(payloads: list[bytes], repeats: int, compression: bool) -> dict:
    """Loopback bytes per put of `payloads`, each `repeats` times, with or without compression."""
    zenoh, receiver, sender = _sessions(compression)
    arrived, done = [0], threading.Event()
    total = len(payloads) * repeats

    def on_sample(sample) -> None:
        arrived[0] += 1
        if arrived[0] == total:
            done.set()

    try:
        subscriber = receiver.declare_subscriber(_KEY, on_sample)
        publisher = sender.declare_publisher(_KEY, congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + _TIMEOUT_S
        while not publisher.matching_status.matching:
            if time.monotonic() > deadline:
                raise RuntimeError("the two sessions did not connect")
            time.sleep(0.01)
        time.sleep(0.5)  # let the connection's own start-up traffic settle
        before = loopback_tx_bytes()
        for _ in range(repeats):
            for payload in payloads:
                publisher.put(payload)
        if not done.wait(_TIMEOUT_S):
            raise RuntimeError(f"{arrived[0]} of {total} samples arrived")
        time.sleep(0.2)  # the last acknowledgements
        after = loopback_tx_bytes()
        subscriber.undeclare()
        publisher.undeclare()
    finally:
        sender.close()
        receiver.close()
    return {"loopback_bytes_per_result": (after - before) / total,
            "payload_bytes_per_result": sum(map(len, payloads)) / len(payloads)}


def measure_inside(follower_weights: str, results: int, repeats: int) -> dict:
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    from bench.missions import follower_results

    messages, _ = follower_results(follower_weights, results)
    rows = []
    for wire in (PAPER_WIRE, COMPACT_WIRE):
        payloads = [encode(message, swarm="skyseg", sender="follower-1", wire=wire) for message in messages]
        for compression in (False, True):
            rows.append({"wire": wire, "transport_compression": compression,
                         **wire_bytes(payloads, repeats, compression)})
    return {"results": results, "repeats": repeats, "hw": list(messages[0].hw), "rows": rows}


def measure(options: Options) -> dict:
    """The four variants, measured in a private network namespace (module docstring)."""
    if os.geteuid() != 0:
        raise BenchError("the compression suite needs root (a private network namespace, unshare --net)")
    from bench.missions import weights

    results = QUICK_RESULTS if options.quick else RESULTS
    repeats = QUICK_REPEATS if options.quick else REPEATS
    command = ["unshare", "--net", sys.executable, "-m", "bench.compression", "--inside",
               "--follower-weights", str(weights(options)[1]), "--results", str(results), "--repeats", str(repeats)]
    completed = subprocess.run(command, capture_output=True, text=True)
    if completed.returncode != 0:
        raise BenchError(f"the measurement in its network namespace failed:\n{completed.stderr[-3000:]}")
    return json.loads(completed.stdout.splitlines()[-1])


def markdown(result: dict) -> str:
    height, width = result["hw"]
    paper = result["rows"][0]["loopback_bytes_per_result"]
    rows = [[row["wire"], "on" if row["transport_compression"] else "off", f"{row['payload_bytes_per_result']:,.0f}",
             f"{row['loopback_bytes_per_result']:,.0f}", f"{row['loopback_bytes_per_result'] / paper:.3f}"]
            for row in result["rows"]]
    return (f"{result['results']} real follower results ({width}x{height}), each put {result['repeats']} times; "
            "loopback bytes of a private network namespace per result:\n\n"
            + markdown_table(["wire", "Zenoh transport compression", "payload B", "on the link B", "link / paper"],
                             rows, right={2, 3, 4}))


def main(argv: list[str] | None = None) -> int:
    """The measurement inside its namespace (`measure` starts it): one JSON line on stdout."""
    parser = argparse.ArgumentParser(prog="python -m bench.compression", description=__doc__.splitlines()[0])
    parser.add_argument("--inside", action="store_true", required=True, help=argparse.SUPPRESS)
    parser.add_argument("--follower-weights", required=True)
    parser.add_argument("--results", type=int, default=RESULTS)
    parser.add_argument("--repeats", type=int, default=REPEATS)
    args = parser.parse_args(argv)
    print(json.dumps(measure_inside(args.follower_weights, args.results, args.repeats)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
