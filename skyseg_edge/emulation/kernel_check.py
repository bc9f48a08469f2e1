"""Check the link model against the kernel: TCP through a veth pair shaped with `tbf`.

Two network namespaces joined by a veth pair; the sender's end has a `tbf` qdisc at the link rate.
A sender process in one namespace writes a planned sequence of messages (result-sized and
BN-stat-sized) over one TCP connection, each at its planned time; a receiver process in the other
records when each message is complete. The link model predicts those times for a point-to-point
link (`Sharing.LINK`) of the same goodput; `run_kernel_check` returns both.

`tbf` counts every frame's Ethernet, IP and TCP headers, the model only payload bytes, so the
qdisc is set to the goodput times WIRE_BYTES_PER_SEGMENT / TCP_PAYLOAD_BYTES_PER_SEGMENT.

    python -m skyseg_edge.emulation.kernel_check --rate 24mbit

needs root and `ip`/`tc`; it creates and always removes its own namespaces and sends nothing
outside them. (The `--serve` and `--send` roles are the two processes it starts.)
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shutil
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

from skyseg_edge.protocol import PAPER_BNSTATS_BYTES, PAPER_RESULT_BYTES
from skyseg_edge.emulation.link import LinkModel, LinkProfile, Sharing, parse_link_profile

#: TCP payload per full segment: MTU 1500 minus IPv4 (20), TCP (20) and timestamp option (12) headers.
TCP_PAYLOAD_BYTES_PER_SEGMENT = 1448
#: What tbf counts for that segment on a veth: the 1500-byte IP packet plus the 14-byte Ethernet header.
WIRE_BYTES_PER_SEGMENT = 1514
#: Bucket depth: a few segments, so that an idle link sends little ahead of its rate.
TBF_BURST_BYTES = 5000
#: Queue limit: larger than the whole sequence, so tbf delays and never drops.
TBF_LIMIT_BYTES = 8_000_000
#: Length prefix of each message on the wire (network-order uint32).
FRAME_HEADER = struct.Struct("!I")

NAMESPACE_PREFIX = "sks-"
_SUBNET = ("10.254.0.1", "10.254.0.2", 30)
_PORT = 47001
_pair_numbers = itertools.count()


@dataclass(frozen=True)
class PlannedMessage:
    send_ms: float
    nbytes: int


#: Results queued behind one another and behind BN stats, then an idle link, then more of both.
DEFAULT_SEQUENCE: tuple[PlannedMessage, ...] = (
    PlannedMessage(0.0, PAPER_RESULT_BYTES),
    PlannedMessage(0.0, PAPER_BNSTATS_BYTES),
    PlannedMessage(0.0, PAPER_RESULT_BYTES),
    PlannedMessage(1300.0, PAPER_BNSTATS_BYTES),
    PlannedMessage(1300.0, PAPER_RESULT_BYTES),
    PlannedMessage(1310.0, PAPER_BNSTATS_BYTES),
)


@dataclass(frozen=True)
class MessageTiming:
    nbytes: int
    send_ms: float
    modelled_delivery_ms: float
    measured_delivery_ms: float

    @property
    def transit_error(self) -> float:
        """Relative error of the modelled transit (delivery minus planned send)."""
        measured_transit_ms = self.measured_delivery_ms - self.send_ms
        return (self.modelled_delivery_ms - self.send_ms) / measured_transit_ms - 1.0


@dataclass(frozen=True)
class KernelCheckResult:
    goodput_bit_s: float
    tbf_rate_bit_s: int
    messages: tuple[MessageTiming, ...]

    @property
    def modelled_total_ms(self) -> float:
        return self.messages[-1].modelled_delivery_ms

    @property
    def measured_total_ms(self) -> float:
        return self.messages[-1].measured_delivery_ms

    @property
    def total_error(self) -> float:
        return self.modelled_total_ms / self.measured_total_ms - 1.0


def netns_unavailable_reason(purpose: str = "the kernel check") -> str | None:
    """Why `purpose` (network namespaces, veth pairs and tc) cannot run here, or None."""
    if os.geteuid() != 0:
        return f"{purpose} needs root (network namespaces and tc)"
    missing = [tool for tool in ("ip", "tc") if shutil.which(tool) is None]
    if missing:
        return f"{purpose} needs {' and '.join(missing)} (iproute2)"
    return None


def _run(*command: str) -> None:
    completed = subprocess.run(command, capture_output=True, text=True, check=False)
    if completed.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed: {completed.stderr.strip()}")


def list_namespaces(prefix: str) -> list[str]:
    """Names of the network namespaces that start with `prefix`."""
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=False).stdout
    return [line.split()[0] for line in listed.splitlines() if line.startswith(prefix)]


def list_own_namespaces() -> list[str]:
    """Namespaces left by this process (names start with the prefix and this pid)."""
    return list_namespaces(f"{NAMESPACE_PREFIX}{os.getpid()}-")


def remove_namespaces(names: Sequence[str]) -> None:
    """Delete namespaces (their veth ends go with them); missing ones are ignored."""
    for name in names:
        subprocess.run(["ip", "netns", "delete", name], capture_output=True, check=False)


def add_veth_pair(namespace_a: str, device_a: str, namespace_b: str, device_b: str) -> None:
    """A veth pair with end `device_a` in `namespace_a` and end `device_b` in `namespace_b`."""
    _run(
        "ip", "link", "add", device_a, "netns", namespace_a, "type", "veth",
        "peer", "name", device_b, "netns", namespace_b,
    )  # fmt: skip


def configure_interface(namespace: str, device: str, address_cidr: str) -> None:
    """Give `device` in `namespace` the address `address_cidr` (e.g. 10.0.0.2/24); bring it and lo up."""
    _run("ip", "-n", namespace, "addr", "add", address_cidr, "dev", device)
    _run("ip", "-n", namespace, "link", "set", device, "up")
    _run("ip", "-n", namespace, "link", "set", "lo", "up")


def add_tbf(namespace: str, device: str, rate_bit_s: int) -> None:
    """Shape what `device` (in `namespace`) sends with tbf at `rate_bit_s`; the queue delays, never drops."""
    _run(
        "ip", "netns", "exec", namespace, "tc", "qdisc", "add", "dev", device, "root", "tbf",
        "rate", f"{rate_bit_s}bit", "burst", str(TBF_BURST_BYTES), "limit", str(TBF_LIMIT_BYTES),
    )  # fmt: skip


class ShapedVethPair:
    """Two namespaces joined by a veth pair whose sender end is shaped by tbf."""

    def __init__(self, tbf_rate_bit_s: int) -> None:
        number = next(_pair_numbers)
        pid = os.getpid()
        self.sender_ns = f"{NAMESPACE_PREFIX}{pid}-{number}-tx"
        self.receiver_ns = f"{NAMESPACE_PREFIX}{pid}-{number}-rx"
        self._sender_dev = f"sks{pid}{number}t"[:15]
        self._receiver_dev = f"sks{pid}{number}r"[:15]
        self.tbf_rate_bit_s = tbf_rate_bit_s
        self.receiver_address = _SUBNET[1]

    def __enter__(self) -> ShapedVethPair:
        try:
            self._create()
        except BaseException:
            self.remove()
            raise
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.remove()

    def _create(self) -> None:
        sender_ip, receiver_ip, prefix = _SUBNET
        _run("ip", "netns", "add", self.sender_ns)
        _run("ip", "netns", "add", self.receiver_ns)
        add_veth_pair(self.sender_ns, self._sender_dev, self.receiver_ns, self._receiver_dev)
        ends = ((self.sender_ns, self._sender_dev, sender_ip), (self.receiver_ns, self._receiver_dev, receiver_ip))
        for ns, dev, address in ends:
            configure_interface(ns, dev, f"{address}/{prefix}")
        add_tbf(self.sender_ns, self._sender_dev, self.tbf_rate_bit_s)

    def remove(self) -> None:
        remove_namespaces([self.sender_ns, self.receiver_ns])

    def python_in(self, ns: str, *arguments: str) -> list[str]:
        return ["ip", "netns", "exec", ns, sys.executable, "-m", "skyseg_edge.emulation.kernel_check", *arguments]


def modelled_deliveries_ms(goodput_bit_s: float, sequence: Sequence[PlannedMessage]) -> list[float]:
    """The link model's delivery times for the sequence on one point-to-point link."""
    links = LinkModel(LinkProfile(name="kernel-check", rate_bit_s=goodput_bit_s, sharing=Sharing.LINK))
    return [
        links.schedule("sender", "receiver", message.nbytes + FRAME_HEADER.size, message.send_ms).delivery_ms
        for message in sequence
    ]


def run_kernel_check(
    goodput_bit_s: float = 24e6, sequence: Sequence[PlannedMessage] = DEFAULT_SEQUENCE, timeout_s: float = 60.0
) -> KernelCheckResult:
    """Send `sequence` through a tbf-shaped veth pair and compare with the link model."""
    tbf_rate_bit_s = round(goodput_bit_s * WIRE_BYTES_PER_SEGMENT / TCP_PAYLOAD_BYTES_PER_SEGMENT)
    plan = json.dumps([[message.send_ms, message.nbytes] for message in sequence])
    with ShapedVethPair(tbf_rate_bit_s) as pair:
        receiver = subprocess.Popen(
            pair.python_in(pair.receiver_ns, "--serve", pair.receiver_address, str(len(sequence))),
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            if receiver.stdout is None or receiver.stdout.readline().strip() != "ready":
                raise RuntimeError("kernel check receiver did not start")
            sender = subprocess.run(
                pair.python_in(pair.sender_ns, "--send", pair.receiver_address, plan),
                capture_output=True,
                text=True,
                timeout=timeout_s,
                check=True,
            )
            received_s = json.loads(receiver.communicate(timeout=timeout_s)[0])
        finally:
            if receiver.poll() is None:
                receiver.kill()
                receiver.wait()
    started_s = json.loads(sender.stdout)["started_s"]
    modelled_ms = modelled_deliveries_ms(goodput_bit_s, sequence)
    messages = tuple(
        MessageTiming(message.nbytes, message.send_ms, modelled, (received - started_s) * 1000.0)
        for message, modelled, received in zip(sequence, modelled_ms, received_s, strict=True)
    )
    return KernelCheckResult(goodput_bit_s=goodput_bit_s, tbf_rate_bit_s=tbf_rate_bit_s, messages=messages)


def _serve(address: str, count: int) -> None:
    """Receiver role: accept one connection, print the monotonic time each message completed."""
    with socket.create_server((address, _PORT)) as server:
        print("ready", flush=True)
        connection, _ = server.accept()
        with connection:
            completed_s: list[float] = []
            buffer = bytearray()
            expected: int | None = None
            while len(completed_s) < count:
                chunk = connection.recv(1 << 20)
                if not chunk:
                    raise RuntimeError(f"connection closed after {len(completed_s)} of {count} messages")
                buffer += chunk
                while True:
                    if expected is None and len(buffer) >= FRAME_HEADER.size:
                        (expected,) = FRAME_HEADER.unpack_from(buffer)
                        del buffer[: FRAME_HEADER.size]
                    if expected is None or len(buffer) < expected:
                        break
                    completed_s.append(time.monotonic())
                    del buffer[:expected]
                    expected = None
    print(json.dumps(completed_s), flush=True)


def _send(address: str, plan_json: str) -> None:
    """Sender role: write each planned message at its time; print the start on the monotonic clock."""
    plan = json.loads(plan_json)
    with socket.create_connection((address, _PORT)) as connection:
        connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        started_s = time.monotonic()
        for send_ms, nbytes in plan:
            time.sleep(max(0.0, started_s + send_ms / 1000.0 - time.monotonic()))
            connection.sendall(FRAME_HEADER.pack(nbytes) + bytes(nbytes))
        connection.shutdown(socket.SHUT_WR)
        connection.recv(1)
    print(json.dumps({"started_s": started_s}), flush=True)


def format_result(result: KernelCheckResult) -> str:
    lines = [
        f"goodput {result.goodput_bit_s / 1e6:g} Mbit/s, "
        f"tbf rate {result.tbf_rate_bit_s} bit/s, burst {TBF_BURST_BYTES} B",
        "| bytes | send ms | modelled delivery ms | measured delivery ms | transit error |",
        "| ---: | ---: | ---: | ---: | ---: |",
    ]
    lines += [
        f"| {m.nbytes:,} | {m.send_ms:.0f} | {m.modelled_delivery_ms:.1f} | "
        f"{m.measured_delivery_ms:.1f} | {m.transit_error:+.1%} |"
        for m in result.messages
    ]
    lines.append(
        f"total: modelled {result.modelled_total_ms:.1f} ms, measured {result.measured_total_ms:.1f} ms, "
        f"error {result.total_error:+.1%}"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m skyseg_edge.emulation.kernel_check", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--rate", default="24mbit", help="link goodput, e.g. 24mbit (default)")
    parser.add_argument("--serve", nargs=2, metavar=("ADDRESS", "COUNT"), help=argparse.SUPPRESS)
    parser.add_argument("--send", nargs=2, metavar=("ADDRESS", "PLAN"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve:
        _serve(args.serve[0], int(args.serve[1]))
        return 0
    if args.send:
        _send(*args.send)
        return 0
    reason = netns_unavailable_reason()
    if reason:
        print(reason, file=sys.stderr)
        return 1
    print(format_result(run_kernel_check(parse_link_profile(f"rate={args.rate}").rate_bit_s)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
