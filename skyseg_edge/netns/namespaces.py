"""Network namespaces, veth pairs and tbf, through iproute2.

The namespace runner builds its swarm network from these (`network.SwarmNetwork`), the kernel
check (`python -m bench kernel`) its shaped veth pair. Every helper runs `ip` (tc through
`ip netns exec`); a command that fails raises RuntimeError naming it and its stderr.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence

#: tbf bucket depth: a few segments, so that an idle link sends little ahead of its rate.
TBF_BURST_BYTES = 5000
#: tbf queue limit: larger than anything queued at once, so tbf delays and never drops.
TBF_LIMIT_BYTES = 8_000_000


def netns_unavailable_reason(purpose: str) -> str | None:
    """Why `purpose` (network namespaces, veth pairs and tc) cannot run here, or None."""
    if os.geteuid() != 0:
        return f"{purpose} needs root (network namespaces and tc)"
    missing = [tool for tool in ("ip", "tc") if shutil.which(tool) is None]
    if missing:
        return f"{purpose} needs {' and '.join(missing)} (iproute2)"
    return None


def run_ip(*arguments: str) -> str:
    """`ip ARGUMENTS...`; its stdout. RuntimeError if it fails."""
    command = ("ip", *arguments)
    completed = subprocess.run(command, capture_output=True, text=True, check=False)
    if completed.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed: {completed.stderr.strip()}")
    return completed.stdout


def add_namespace(name: str) -> None:
    """A new network namespace `name`."""
    run_ip("netns", "add", name)


def list_namespaces(prefix: str) -> list[str]:
    """Names of the network namespaces that start with `prefix`."""
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=False).stdout
    return [line.split()[0] for line in listed.splitlines() if line.startswith(prefix)]


def remove_namespaces(names: Sequence[str]) -> None:
    """Delete namespaces (their veth ends go with them); missing ones are ignored."""
    for name in names:
        subprocess.run(["ip", "netns", "delete", name], capture_output=True, check=False)


def add_veth_pair(namespace_a: str, device_a: str, namespace_b: str, device_b: str) -> None:
    """A veth pair with end `device_a` in `namespace_a` and end `device_b` in `namespace_b`."""
    run_ip(
        "link", "add", device_a, "netns", namespace_a, "type", "veth",
        "peer", "name", device_b, "netns", namespace_b,
    )  # fmt: skip


def configure_interface(namespace: str, device: str, address_cidr: str) -> None:
    """Give `device` in `namespace` the address `address_cidr` (e.g. 10.0.0.2/24); bring it and lo up."""
    run_ip("-n", namespace, "addr", "add", address_cidr, "dev", device)
    run_ip("-n", namespace, "link", "set", device, "up")
    run_ip("-n", namespace, "link", "set", "lo", "up")


def add_tbf(namespace: str, device: str, rate_bit_s: int) -> None:
    """Shape what `device` (in `namespace`) sends with tbf at `rate_bit_s`; the queue delays, never drops."""
    run_ip(
        "netns", "exec", namespace, "tc", "qdisc", "add", "dev", device, "root", "tbf",
        "rate", f"{rate_bit_s}bit", "burst", str(TBF_BURST_BYTES), "limit", str(TBF_LIMIT_BYTES),
    )  # fmt: skip
