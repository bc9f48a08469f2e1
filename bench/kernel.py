"""The link model against the kernel: TCP through a veth pair shaped with `tbf`.

Two network namespaces joined by a veth pair; the sender's end has a `tbf` qdisc at the link rate.
A sender process in one namespace writes a planned sequence of messages (result-sized and
BN-stat-sized) over one TCP connection, each at its planned time; a receiver process in the other
records when each message is complete. The link model predicts those times for a point-to-point
link (`Sharing.LINK`) of the same goodput; `run_kernel_check` returns both.

`tbf` counts every frame's Ethernet, IP and TCP headers, the model only payload bytes, so the
qdisc is set to the goodput times WIRE_BYTES_PER_SEGMENT / TCP_PAYLOAD_BYTES_PER_SEGMENT.

    python -m bench kernel                        # 24, 12 and 100 Mbit/s (--quick: 24 only)
    python -m bench kernel --link rate=24mbit     # the goodputs of the --link profiles

needs root and `ip`/`tc`; it creates and always removes its own namespaces and sends nothing
outside them. The receiver and the sender are `python -m bench.kernel --serve ...` and
`python -m bench.kernel --send ...`, started inside the namespaces; they are not for use by hand.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass

from bench.harness import REPO_ROOT, BenchError, Options
from skyseg_edge.protocol import PAPER_BNSTATS_BYTES, PAPER_RESULT_BYTES
from skyseg_edge.emulation.link import LinkModel, LinkProfile, Sharing, parse_link_profile
from skyseg_edge.netns.namespaces import (
    TBF_BURST_BYTES,
    add_namespace,
    add_tbf,
    add_veth_pair,
    configure_interface,
    list_namespaces,
    netns_unavailable_reason,
    remove_namespaces,
)

NAME = "kernel"
TITLE = "Kernel check: the link model against TCP through a tbf-shaped veth pair"

#: TCP payload per full segment: MTU 1500 minus IPv4 (20), TCP (20) and timestamp option (12) headers.
TCP_PAYLOAD_BYTES_PER_SEGMENT = 1448
#: What tbf counts for that segment on a veth: the 1500-byte IP packet plus the 14-byte Ethernet header.
WIRE_BYTES_PER_SEGMENT = 1514
#: Length prefix of each message on the wire (network-order uint32).
FRAME_HEADER = struct.Struct("!I")

NAMESPACE_PREFIX = "sks-"
_SUBNET = ("10.254.0.1", "10.254.0.2", 30)
_PORT = 47001
_pair_numbers = itertools.count()

#: The goodputs checked by default (the first alone with --quick).
DEFAULT_LINKS = ("rate=24mbit", "rate=12mbit", "rate=100mbit")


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

    def to_json(self) -> dict:
        return {
            "goodput_bit_s": self.goodput_bit_s,
            "tbf_rate_bit_s": self.tbf_rate_bit_s,
            "tbf_burst_bytes": TBF_BURST_BYTES,
            "messages": [{**asdict(m), "transit_error": m.transit_error} for m in self.messages],
            "modelled_total_ms": self.modelled_total_ms,
            "measured_total_ms": self.measured_total_ms,
            "total_error": self.total_error,
        }

    @classmethod
    def from_json(cls, value: dict) -> KernelCheckResult:
        messages = tuple(
            MessageTiming(m["nbytes"], m["send_ms"], m["modelled_delivery_ms"], m["measured_delivery_ms"])
            for m in value["messages"]
        )
        return cls(value["goodput_bit_s"], value["tbf_rate_bit_s"], messages)


def list_own_namespaces() -> list[str]:
    """Namespaces left by this process (names start with the prefix and this pid)."""
    return list_namespaces(f"{NAMESPACE_PREFIX}{os.getpid()}-")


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
        add_namespace(self.sender_ns)
        add_namespace(self.receiver_ns)
        add_veth_pair(self.sender_ns, self._sender_dev, self.receiver_ns, self._receiver_dev)
        ends = ((self.sender_ns, self._sender_dev, sender_ip), (self.receiver_ns, self._receiver_dev, receiver_ip))
        for ns, dev, address in ends:
            configure_interface(ns, dev, f"{address}/{prefix}")
        add_tbf(self.sender_ns, self._sender_dev, self.tbf_rate_bit_s)

    def remove(self) -> None:
        remove_namespaces([self.sender_ns, self.receiver_ns])

    def python_in(self, ns: str, *arguments: str) -> list[str]:
        """This module's command line `arguments` (a role), run inside namespace `ns`."""
        return ["ip", "netns", "exec", ns, sys.executable, "-m", "bench.kernel", *arguments]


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
            cwd=REPO_ROOT,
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
                cwd=REPO_ROOT,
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


def link_goodput_bit_s(text: str) -> float:
    """The goodput of a --link profile; BenchError if the profile models more than a rate."""
    profile = parse_link_profile(text)
    if profile.latency_ms or profile.jitter_ms or profile.loss or profile.rate_bit_s == float("inf"):
        raise BenchError(f"--link {text}: the kernel check shapes a finite rate only (no latency, jitter or loss)")
    return profile.rate_bit_s


def measure(options: Options) -> dict:
    reason = netns_unavailable_reason("the kernel check")
    if reason:
        raise BenchError(reason)
    links = options.pick("links", DEFAULT_LINKS, DEFAULT_LINKS[:1])
    return {"checks": [run_kernel_check(link_goodput_bit_s(link)).to_json() for link in links]}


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


def markdown(result: dict) -> str:
    return "\n\n".join(format_result(KernelCheckResult.from_json(check)) for check in result["checks"])


def main(argv: Sequence[str] | None = None) -> int:
    """The two roles started inside the namespaces."""
    parser = argparse.ArgumentParser(prog="python -m bench.kernel", description="a role of `python -m bench kernel`")
    roles = parser.add_mutually_exclusive_group(required=True)
    roles.add_argument("--serve", nargs=2, metavar=("ADDRESS", "COUNT"), help="receive COUNT messages")
    roles.add_argument("--send", nargs=2, metavar=("ADDRESS", "PLAN"), help="send the planned messages")
    args = parser.parse_args(argv)
    if args.serve:
        _serve(args.serve[0], int(args.serve[1]))
    else:
        _send(*args.send)
    return 0


if __name__ == "__main__":
    sys.exit(main())
