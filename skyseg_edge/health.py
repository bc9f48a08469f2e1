"""The container health check: does the node's Zenoh listener accept connections?

A node opens its Zenoh session at start and keeps it open until it exits, so a TCP connection
to each of its listen endpoints succeeding means the node is up and reachable by its peers.
The endpoints are the node's own: `SKYSEG_ZENOH_LISTEN`, else the `listen` of the
`SKYSEG_ZENOH_CONFIG` (or `ZENOH_CONFIG`) file. Endpoints with port 0 (any free port) cannot be checked.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Sequence

from skyseg_edge.transport import ZenohSettings

CONNECT_TIMEOUT_S = 2.0


def listen_endpoints() -> list[str]:
    """The listen endpoints the node's environment configures (variable, else config file)."""
    settings = ZenohSettings.from_env()
    if settings.listen is not None:
        return list(settings.listen)
    if settings.config_file is None:
        return []
    return json.loads(settings.to_zenoh_config().get_json("listen/endpoints"))


def tcp_address(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a `tcp/HOST:PORT` or `tls/HOST:PORT` endpoint (TLS runs over TCP) with a
    fixed port, else None."""
    protocol, _, address = endpoint.partition("/")
    host, _, port = address.split("#", 1)[0].split("?", 1)[0].rpartition(":")
    if protocol not in ("tcp", "tls") or not host or not port.isdigit() or int(port) == 0:
        return None
    return host.strip("[]"), int(port)


def check(endpoints: Sequence[str]) -> list[str]:
    """Problems found (empty: healthy): each checkable endpoint must accept a TCP connection."""
    problems = []
    for endpoint in endpoints:
        address = tcp_address(endpoint)
        if address is None:
            continue
        try:
            with socket.create_connection(address, timeout=CONNECT_TIMEOUT_S):
                pass
        except OSError as error:
            problems.append(f"{endpoint}: {error}")
    return problems
