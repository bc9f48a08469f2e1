"""The kernel's link counters against the nodes' own byte counters.

Every node counts the payload bytes it sent and received (its report: the leader's
`OUT/leader.json`, a follower's `--report` file); the kernel counts every byte on the service's
eth0, both ways: the same payloads plus Ethernet, IP and TCP headers, the TCP acknowledgements
of what the other side sent, Zenoh's framing and keep-alives, declarations, liveliness tokens
and gossip. A link's overhead is its kernel bytes (sent + received) over its payload bytes,
minus one; the acknowledgements of a direction travel the other way, so the overhead is a
property of the link, not of one direction. Links that carry the swarm's data (at least
`DATA_LINK_MIN_BYTES` of payload: the leader's and the followers') are the ones to compare; the
router's link carries discovery and has no report.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

from skyseg_edge.netns.network import LinkCounters

#: A link with less payload than this carries control traffic only.
DATA_LINK_MIN_BYTES = 100_000


@dataclass(frozen=True)
class LinkTraffic:
    """One service's link: kernel bytes and packets, and the payload bytes its node counted."""

    service: str
    kernel: LinkCounters
    #: None where the service has no report (the router, a follower without --report).
    payload_sent: int | None
    payload_received: int | None

    @property
    def kernel_bytes(self) -> int:
        return self.kernel.tx_bytes + self.kernel.rx_bytes

    @property
    def payload_bytes(self) -> int | None:
        if self.payload_sent is None or self.payload_received is None:
            return None
        return self.payload_sent + self.payload_received

    @property
    def carries_data(self) -> bool:
        return self.payload_bytes is not None and self.payload_bytes >= DATA_LINK_MIN_BYTES

    @property
    def overhead(self) -> float | None:
        """Kernel bytes over payload bytes, minus one (0.02: 2% protocol overhead)."""
        if not self.payload_bytes:
            return None
        return self.kernel_bytes / self.payload_bytes - 1.0

    def to_json(self) -> dict:
        return {**asdict(self), "kernel_bytes": self.kernel_bytes, "payload_bytes": self.payload_bytes,
                "carries_data": self.carries_data, "overhead": self.overhead}


def report_payload_bytes(report: Mapping) -> tuple[int, int]:
    """(sent, received) payload bytes a node's report counts over all its links."""
    sent, received = (sum(tally["payload_bytes"] for tally in report[direction]["by_link"].values())
                      for direction in ("sent", "received"))
    return sent, received


def compare(counters: Mapping[str, LinkCounters], reports: Mapping[str, Path | None]) -> list[LinkTraffic]:
    """Every service's link; `reports` maps services to their report file (None, or a file that
    was not written, leaves the payload bytes unknown)."""
    traffic = []
    for service, link in counters.items():
        path = reports.get(service)
        sent, received = report_payload_bytes(json.loads(path.read_text())) if path and path.exists() else (None, None)
        traffic.append(LinkTraffic(service, link, sent, received))
    return traffic


def format_traffic(traffic: list[LinkTraffic]) -> str:
    """A Markdown table of `traffic`."""

    def number(value: int | None) -> str:
        return "-" if value is None else f"{value:,}"

    lines = ["| link | kernel sent | payload sent | kernel received | payload received | overhead |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for row in traffic:
        overhead = "-" if row.overhead is None else f"{row.overhead:+.2%}"
        mark = " (no report)" if row.payload_bytes is None else "" if row.carries_data else " (control)"
        lines.append(f"| {row.service}{mark} | {row.kernel.tx_bytes:,} | "
                     f"{number(row.payload_sent)} | {row.kernel.rx_bytes:,} | {number(row.payload_received)} | "
                     f"{overhead} |")
    return "\n".join(lines)
