"""Zenoh against a plain TCP socket between two processes on loopback, and our result's transit.

    python -m bench.transport [--quick] [--json PATH|-]    (or: python -m bench transport [--quick])

Payloads: 100 B (a control message), 71,488 B (BN stats of the paper's follower) and 1,440,000 B
(a 600x400 refinement result). For each transport, an echo server runs in a child process:
- one-way latency = ping-pong round trip / 2 (p50, p95);
- throughput = payload bytes of a back-to-back burst / time until the server acknowledges the
  last one.
Zenoh uses the project's session config (peer, explicit 127.0.0.1 endpoints, BLOCK congestion
control, shared memory off), and once more with Zenoh's shared memory allowed (what Zenoh does by
default between processes of one host). It copies each payload out of Zenoh as a Python app
does (`payload.to_bytes()`); TCP
sends length-prefixed frames (`sendmsg` of header + payload, TCP_NODELAY) and receives into a
preallocated buffer. Zenoh and TCP rounds are interleaved, so load on the machine hits both alike.

Then, for our RefinementResult (600x400): publish-to-decoded time, from `sent_wall_ns` (stamped
when `Transport.send_result` encodes) to `Transport.decode` returning in the leader's consumer
thread, results sent every 20 ms so none waits behind another; over plain TCP and over mutual
TLS with the swarm's access list (what `--secure` flies: identities issued for the run), in
alternating halves of the count so load on the machine hits both alike.
"""

from __future__ import annotations

import argparse
import queue
import select
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.harness import REPO_ROOT, Options, machine_info, machine_line
from skyseg_edge.arguments import STDOUT, add_json_argument, write_json_output
from skyseg_edge.certs import identity_files, issue_swarm
from skyseg_edge.protocol import RefinementResult
import zenoh

from skyseg_edge.transport import (
    Transport,
    ZenohSettings,
    free_loopback_ports,
    loopback_endpoint,
    stop_on_signals,
)
from skyseg_edge.transport import keys
from skyseg_edge.transport.access import access_control

NAME = "transport"
TITLE = "Transport: Zenoh against a TCP socket"

#: Control message; BN stats of the paper's DeepLabv3+ (17,872 ch x 4 B); 600x400 result (x 6 B).
PAYLOAD_SIZES = (100, 71_488, 1_440_000)
#: Round trips per payload size and round, and rounds (interleaved Zenoh / TCP).
PINGS = {100: 100, 71_488: 40, 1_440_000: 10}
ROUNDS, QUICK_ROUNDS = 20, 3
#: Messages per throughput burst.
BURST = {100: 5_000, 71_488: 300, 1_440_000: 40}
QUICK_BURST = {100: 1_000, 71_488: 100, 1_440_000: 15}
RESULT_HW = (400, 600)
RESULT_COUNT, QUICK_RESULT_COUNT = 300, 50
RESULT_INTERVAL_S = 0.020
#: The target for a result's publish-to-decoded time on loopback.
RESULT_TARGET_P50_MS = 2.0

PING_KEY, PONG_KEY = "bench/ping", "bench/pong"
SWARM = "skyseg-bench"
OP_ECHO, OP_BURST = b"E", b"B"
#: Out-of-band message header: op (1 B) + messages left in the burst (u64), little-endian.
OP_HEADER = struct.Struct("<cQ")
#: TCP frame header: payload length (u32) + op header.
TCP_HEADER = struct.Struct("<IcQ")
START_TIMEOUT_S = 20.0
REPLY_TIMEOUT_S = 30.0


def raw_session(settings: ZenohSettings) -> zenoh.Session:
    """A bare Zenoh session under the project's configuration: what this suite measures."""
    return zenoh.open(settings.to_zenoh_config())


def raw_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher as the transport declares one for large payloads (blocking, never dropped)."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


# -- servers (child processes) ---------------------------------------------------------------


def serve_zenoh(listen_port: int, connect_port: int, shared_memory: bool) -> None:
    """Echo pings on PONG_KEY; acknowledge the last message of a burst."""
    settings = ZenohSettings(
        listen=[loopback_endpoint(listen_port)],
        connect=[loopback_endpoint(connect_port)],
        allow_shared_memory=shared_memory,
    )
    with stop_on_signals() as stop:
        session = raw_session(settings)
        try:
            pong = raw_publisher(session, PONG_KEY)

            def on_ping(sample) -> None:
                # Echoing from the callback keeps the server minimal; a round trip has one
                # message in flight, and a burst only acknowledges its last message.
                op, left = OP_HEADER.unpack(sample.attachment.to_bytes())
                payload = sample.payload.to_bytes()
                if op == OP_ECHO:
                    pong.put(payload)
                elif left == 0:
                    pong.put(b"ack")

            session.declare_subscriber(PING_KEY, on_ping)
            while not pong.matching_status.matching and not stop.is_set():
                time.sleep(0.01)
            print("READY", flush=True)
            stop.wait()
        finally:
            session.close()


def _recv_exact(sock: socket.socket, view: memoryview) -> bool:
    """Fill `view` from `sock`; False if the peer closed."""
    got = 0
    while got < len(view):
        n = sock.recv_into(view[got:])
        if n == 0:
            return False
        got += n
    return True


def _send_frame(sock: socket.socket, op: bytes, left: int, payload: bytes | memoryview) -> None:
    sock.sendmsg([TCP_HEADER.pack(len(payload), op, left), payload])


def serve_tcp(port: int) -> None:
    """Echo frames back; acknowledge the last frame of a burst. Ends when the client closes."""
    server = socket.create_server(("127.0.0.1", port))
    print("READY", flush=True)
    conn, _ = server.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    header = bytearray(TCP_HEADER.size)
    buffer = bytearray(max(PAYLOAD_SIZES))
    with conn, server:
        while _recv_exact(conn, memoryview(header)):
            size, op, left = TCP_HEADER.unpack(header)
            if not _recv_exact(conn, memoryview(buffer)[:size]):
                return
            if op == OP_ECHO:
                _send_frame(conn, OP_ECHO, 0, memoryview(buffer)[:size])
            elif left == 0:
                _send_frame(conn, OP_ECHO, 0, b"ack")


def result_settings(role: str, listen_port: int, connect_port: int | None, identities: Path | None) -> ZenohSettings:
    """The settings of the result transit's leader or follower: plain TCP, or (`identities`)
    mutual TLS with the node's identity and the swarm's access list, as `--secure` gives."""
    protocol = "tcp" if identities is None else "tls"
    connect = None if connect_port is None else [loopback_endpoint(connect_port, protocol)]
    if identities is None:
        return ZenohSettings(listen=[loopback_endpoint(listen_port)], connect=connect)
    node = keys.node_name(role, 0 if role == keys.LEADER else 1)
    return ZenohSettings(listen=[loopback_endpoint(listen_port, protocol)], connect=connect,
                         tls=identity_files(identities, node), access_control=access_control(SWARM, 1))


def send_results(listen_port: int, connect_port: int, count: int, identities: Path | None = None) -> None:
    """A follower that sends `count` 600x400 results to the leader, one every 20 ms."""
    settings = result_settings(keys.FOLLOWER, listen_port, connect_port, identities)
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 23, RESULT_HW).astype(np.int16)
    probabilities = rng.random(RESULT_HW, dtype=np.float32)
    with stop_on_signals() as stop, Transport(settings, swarm=SWARM, role="follower", node_id=1) as transport:
        transport.announce()
        if not transport.wait_for_subscribers(keys.result_key(SWARM, 1), START_TIMEOUT_S):
            return
        print("READY", flush=True)
        for frame_id in range(count):
            if stop.is_set():
                break
            result = RefinementResult(
                frame_id=frame_id, follower_id=1, patch=(0, 0), labels=labels, probabilities=probabilities
            )
            transport.send_result(result)
            time.sleep(RESULT_INTERVAL_S)
        stop.wait()


# -- clients (this process) ------------------------------------------------------------------


class Child:
    """A server started with `python -m bench.transport --serve ...`, stopped on `close()`."""

    def __init__(self, *args: object) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "bench.transport", "--serve", *map(str, args)],
            cwd=REPO_ROOT,
            stdout=subprocess.PIPE,
            text=True,
        )
        ready, _, _ = select.select([self.process.stdout], [], [], START_TIMEOUT_S)
        if not ready or self.process.stdout.readline().strip() != "READY":
            self.close()
            raise RuntimeError(f"bench server {args[0]} did not start")

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)


class ZenohClient:
    def __init__(self, listen_port: int, shared_memory: bool) -> None:
        settings = ZenohSettings(listen=[loopback_endpoint(listen_port)], allow_shared_memory=shared_memory)
        self.session = raw_session(settings)
        self.ping = raw_publisher(self.session, PING_KEY)
        self.pong = self.session.declare_subscriber(PONG_KEY)

    def wait_matched(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self.ping.matching_status.matching:
            if time.monotonic() > deadline:
                raise RuntimeError("the Zenoh bench server never subscribed")
            time.sleep(0.01)

    def _reply(self) -> bytes:
        sample = self.pong.recv()
        return sample.payload.to_bytes()

    def round_trip(self, payload: bytes) -> bytes:
        self.ping.put(payload, attachment=OP_HEADER.pack(OP_ECHO, 0))
        return self._reply()

    def burst(self, payload: bytes, count: int) -> None:
        for left in range(count - 1, -1, -1):
            self.ping.put(payload, attachment=OP_HEADER.pack(OP_BURST, left))
        self._reply()

    def close(self) -> None:
        self.session.close()


class TcpClient:
    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=REPLY_TIMEOUT_S)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.header = bytearray(TCP_HEADER.size)
        self.buffer = bytearray(max(PAYLOAD_SIZES))

    def _reply(self) -> memoryview:
        if not _recv_exact(self.sock, memoryview(self.header)):
            raise RuntimeError("the TCP bench server closed the connection")
        size = TCP_HEADER.unpack(self.header)[0]
        reply = memoryview(self.buffer)[:size]
        _recv_exact(self.sock, reply)
        return reply

    def round_trip(self, payload: bytes) -> memoryview:
        _send_frame(self.sock, OP_ECHO, 0, payload)
        return self._reply()

    def burst(self, payload: bytes, count: int) -> None:
        for left in range(count - 1, -1, -1):
            _send_frame(self.sock, OP_BURST, left, payload)
        self._reply()

    def close(self) -> None:
        self.sock.close()


def _percentiles_ms(samples_ns: list[int]) -> dict:
    p50, p95 = np.percentile(np.asarray(samples_ns, dtype=np.float64) / 1e6, [50, 95])
    return {"p50_ms": round(float(p50), 4), "p95_ms": round(float(p95), 4)}


def measure_transports(quick: bool) -> list[dict]:
    """One-way latency and throughput of each transport for each payload size."""
    rounds = QUICK_ROUNDS if quick else ROUNDS
    burst = QUICK_BURST if quick else BURST
    clients, children = {}, []
    try:
        for name, shared_memory in (("zenoh", False), ("zenoh_shm", True)):
            client_port, server_port = free_loopback_ports(2)
            clients[name] = ZenohClient(client_port, shared_memory)
            children.append(Child("zenoh", server_port, client_port, int(shared_memory)))
            clients[name].wait_matched()
        (tcp_port,) = free_loopback_ports(1)
        children.append(Child("tcp", tcp_port))
        clients["tcp"] = TcpClient(tcp_port)
        one_way_ns, throughput = _measure(clients, rounds, burst)
    finally:
        for client in clients.values():
            client.close()
        for child in children:
            child.close()
    rows = []
    for size in PAYLOAD_SIZES:
        row = {"payload_bytes": size}
        for name in clients:
            row[name] = {
                "one_way": _percentiles_ms(one_way_ns[name, size]),
                "round_trips": len(one_way_ns[name, size]),
                "throughput_MB_s": round(throughput[name, size], 1),
                "burst_messages": burst[size],
            }
        for name in ("zenoh", "zenoh_shm"):
            row[f"{name}_over_tcp"] = {
                "one_way_p50": round(row[name]["one_way"]["p50_ms"] / row["tcp"]["one_way"]["p50_ms"], 2),
                "throughput": round(row[name]["throughput_MB_s"] / row["tcp"]["throughput_MB_s"], 2),
            }
        rows.append(row)
    return rows


def _measure(clients: dict, rounds: int, burst: dict[int, int]) -> tuple[dict, dict]:
    """Round trips interleaved across clients, then one burst per client and size."""
    payloads = {size: np.random.default_rng(size).bytes(size) for size in PAYLOAD_SIZES}
    for client in clients.values():  # warm up connections and buffers
        for payload in payloads.values():
            if len(client.round_trip(payload)) != len(payload):
                raise RuntimeError("the echo server returned a different payload")
    one_way_ns = {(name, size): [] for name in clients for size in PAYLOAD_SIZES}
    for _ in range(rounds):
        for size, payload in payloads.items():
            for name, client in clients.items():
                for _ in range(PINGS[size]):
                    start = time.perf_counter_ns()
                    client.round_trip(payload)
                    one_way_ns[name, size].append((time.perf_counter_ns() - start) // 2)
    throughput = {}
    for size, payload in payloads.items():
        for name, client in clients.items():
            start = time.perf_counter()
            client.burst(payload, burst[size])
            throughput[name, size] = burst[size] * size / (time.perf_counter() - start) / 1e6
    return one_way_ns, throughput


def _result_samples(count: int, identities: Path | None, transit_ns: list[int], decode_ns: list[int]) -> int:
    """Receive `count` results from a follower process into the sample lists; the payload size."""
    leader_port, follower_port = free_loopback_ports(2)
    inbox: queue.Queue = queue.Queue()
    settings = result_settings(keys.LEADER, leader_port, None, identities)
    with Transport(settings, swarm=SWARM, role="leader", node_id=0) as leader:
        leader.subscribe_results(inbox)
        follower = Child("results", follower_port, leader_port, count, identities or "-")
        try:
            for _ in range(count):
                received = inbox.get(timeout=REPLY_TIMEOUT_S)
                delivery = leader.decode(received, num_classes=23)
                if delivery is None:
                    raise RuntimeError(f"a result failed to decode: {leader.counters.snapshot()['malformed']}")
                decoded_ns = time.time_ns()
                transit_ns.append(decoded_ns - delivery.envelope.sent_wall_ns)
                decode_ns.append(decoded_ns - received.received_wall_ns)
        finally:
            follower.close()
    return delivery.envelope.payload_bytes


def measure_result_transit(quick: bool) -> tuple[dict, dict]:
    """Publish-to-decoded time of 600x400 RefinementResults, follower process -> leader: over
    plain TCP and over mutual TLS with the access list, in alternating halves."""
    count = QUICK_RESULT_COUNT if quick else RESULT_COUNT
    samples = {False: ([], []), True: ([], [])}
    with tempfile.TemporaryDirectory(prefix="bench-transport-") as folder:
        identities = Path(folder)
        issue_swarm(identities, swarm=SWARM, followers=1)
        for half in (count // 2, count - count // 2):
            for secure in (False, True):
                payload_bytes = _result_samples(half, identities if secure else None, *samples[secure])
    plain, tls = (_transit_record(count, payload_bytes, *samples[secure]) for secure in (False, True))
    return plain, tls


def _transit_record(count: int, payload_bytes: int, transit_ns: list[int], decode_ns: list[int]) -> dict:
    publish_to_decoded = _percentiles_ms(transit_ns)
    return {
        "hw": list(RESULT_HW),
        "payload_bytes": payload_bytes,
        "count": count,
        "publish_to_decoded": publish_to_decoded,
        "received_to_decoded": _percentiles_ms(decode_ns),
        "target_p50_ms": RESULT_TARGET_P50_MS,
        "meets_target": publish_to_decoded["p50_ms"] <= RESULT_TARGET_P50_MS,
    }


def measure(options: Options) -> dict:
    """The `transport` suite of `python -m bench`: Zenoh vs TCP rows and the result's transit."""
    plain, tls = measure_result_transit(options.quick)
    return {
        "quick": options.quick,
        "transports": measure_transports(options.quick),
        "result": plain,
        "result_tls": tls,
        "tls_over_plain_p50": tls["publish_to_decoded"]["p50_ms"] / plain["publish_to_decoded"]["p50_ms"],
    }


def run(quick: bool = False) -> dict:
    """Zenoh vs TCP rows, the result's publish-to-decoded time, and the machine."""
    return {**measure(Options(quick=quick)), "machine": machine_info()}


TRANSPORT_LABELS = {
    "zenoh": "Zenoh (project config)",
    "zenoh_shm": "Zenoh + shared memory",
    "tcp": "TCP socket",
}


def markdown(result: dict) -> str:
    lines = [
        f"Loopback, two processes ({'quick' if result['quick'] else 'full'} run)",
        "",
        "| payload B | transport | one-way p50 ms | one-way p95 ms | p50 / TCP | MB/s | MB/s / TCP |",
        "| ---: | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for row in result["transports"]:
        for name, label in TRANSPORT_LABELS.items():
            stats = row[name]
            ratio = row.get(f"{name}_over_tcp", {"one_way_p50": 1.0, "throughput": 1.0})
            lines.append(
                f"| {row['payload_bytes']:,} | {label} | {stats['one_way']['p50_ms']:.3f} "
                f"| {stats['one_way']['p95_ms']:.3f} | {ratio['one_way_p50']:.2f} "
                f"| {stats['throughput_MB_s']:,.0f} | {ratio['throughput']:.2f} |"
            )
    transit = result["result"]
    height, width = transit["hw"]
    lines += [
        "",
        f"RefinementResult {width}x{height} ({transit['payload_bytes']:,} B payload), {transit['count']} sent "
        f"every {RESULT_INTERVAL_S * 1000:.0f} ms over each link, alternating halves (target p50 <= "
        f"{transit['target_p50_ms']} ms)",
        "",
        "| link | publish-to-decoded p50 ms | p95 ms | received-to-decoded p50 ms | target |",
        "| --- | ---: | ---: | ---: | --- |",
    ]
    for label, record in (("plain TCP", transit), ("mutual TLS + access list", result["result_tls"])):
        lines.append(f"| {label} | {record['publish_to_decoded']['p50_ms']:.3f} | "
                     f"{record['publish_to_decoded']['p95_ms']:.3f} | {record['received_to_decoded']['p50_ms']:.3f} | "
                     f"{'met' if record['meets_target'] else 'NOT met'} |")
    lines += ["", f"- TLS / plain, publish-to-decoded p50: {result['tls_over_plain_p50']:.2f}x"]
    return "\n".join(lines)


def serve(args: list[str]) -> None:
    kind, *ports = args
    if kind == "zenoh":
        serve_zenoh(int(ports[0]), int(ports[1]), shared_memory=ports[2] == "1")
    elif kind == "tcp":
        serve_tcp(int(ports[0]))
    else:
        send_results(int(ports[0]), int(ports[1]), int(ports[2]), None if ports[3] == "-" else Path(ports[3]))


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.transport", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer round trips (under a minute)")
    add_json_argument(parser, "the results too (-: only the JSON)")
    parser.add_argument("--serve", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        serve(args.serve)
        return
    result = run(quick=args.quick)
    if args.json != STDOUT:
        print(machine_line(result["machine"]) + "\n\n" + markdown(result))
    if args.json:
        write_json_output(args.json, result)


if __name__ == "__main__":
    main()
