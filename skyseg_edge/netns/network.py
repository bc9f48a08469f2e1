"""The swarm's network: one namespace per service, each linked to one bridge, all in namespaces.

    <prefix>-net       br0 (no address) ── port0 ── port1 ── port2 ...
                                              │        │        │   veth pairs
    <prefix>-router                          eth0     │        │   10.77.0.10/24
    <prefix>-leader                                   eth0     │   10.77.0.11/24
    <prefix>-follower-1                                       eth0  10.77.0.21/24

The bridge lives in a namespace of its own, so the host's namespace gets nothing but the
namespace names; the bridge has no address and no namespace has a default route, so no packet
can leave. A member's link can be shaped with tbf at a rate, in both directions (on its eth0
for what it sends, on its bridge port for what it receives). `counters()` reads the kernel's
byte and packet counters of every member's eth0: tx is what the service sent.

It is built with the helpers of `netns.namespaces`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

from skyseg_edge.netns.namespaces import (
    add_namespace,
    add_tbf,
    add_veth_pair,
    configure_interface,
    remove_namespaces,
    run_ip,
)

#: The service's end of its veth pair, as in a container.
SERVICE_DEVICE = "eth0"
BRIDGE = "br0"


@dataclass(frozen=True)
class Member:
    """A service on the network: its address with prefix length (`10.77.0.11/24`), optional tbf rate."""

    service: str
    address: str
    rate_bit_s: int | None = None


@dataclass(frozen=True)
class LinkCounters:
    """The kernel's counters of a service's eth0 (tx: sent by the service)."""

    rx_bytes: int
    rx_packets: int
    tx_bytes: int
    tx_packets: int


class SwarmNetwork:
    """The namespaces, veth pairs and bridge of one deployment, named from `prefix`."""

    def __init__(self, prefix: str, members: Sequence[Member]) -> None:
        self.prefix = prefix
        self.members = tuple(members)

    @property
    def network_namespace(self) -> str:
        return f"{self.prefix}-net"

    def namespace(self, service: str) -> str:
        return f"{self.prefix}-{service}"

    @property
    def namespaces(self) -> list[str]:
        return [self.network_namespace, *(self.namespace(member.service) for member in self.members)]

    def create(self) -> None:
        """Create everything; on any failure remove what was made and raise."""
        try:
            self._create()
        except BaseException:
            self.remove()
            raise

    def _create(self) -> None:
        hub = self.network_namespace
        add_namespace(hub)
        run_ip("-n", hub, "link", "add", BRIDGE, "type", "bridge")
        run_ip("-n", hub, "link", "set", BRIDGE, "up")
        for index, member in enumerate(self.members):
            namespace, port = self.namespace(member.service), f"port{index}"
            add_namespace(namespace)
            add_veth_pair(namespace, SERVICE_DEVICE, hub, port)
            run_ip("-n", hub, "link", "set", port, "master", BRIDGE, "up")
            configure_interface(namespace, SERVICE_DEVICE, member.address)
            if member.rate_bit_s is not None:
                add_tbf(namespace, SERVICE_DEVICE, member.rate_bit_s)
                add_tbf(hub, port, member.rate_bit_s)

    def counters(self) -> dict[str, LinkCounters]:
        """The kernel counters of every member's eth0, by service."""
        result = {}
        for member in self.members:
            (link,) = json.loads(run_ip("-j", "-s", "-n", self.namespace(member.service), "link", "show",
                                     "dev", SERVICE_DEVICE))
            stats = link["stats64"]
            result[member.service] = LinkCounters(stats["rx"]["bytes"], stats["rx"]["packets"],
                                                  stats["tx"]["bytes"], stats["tx"]["packets"])
        return result

    def remove(self) -> None:
        """Delete the namespaces (veth pairs and bridge go with them); missing ones are ignored."""
        remove_namespaces(self.namespaces)
