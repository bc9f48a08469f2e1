"""The nodes' Zenoh options and the roles' default topology.

Embedded default topology (no router): the leader listens on `tcp/127.0.0.1:7447`; followers
listen on a free loopback port and connect to the leader; gossip scouting tells followers about
each other, so BN statistics go follower to follower directly. Deployments override endpoints
with `--listen` / `--connect`, a JSON5 file (`--zenoh-config`) or the SKYSEG_ZENOH_* variables
(precedence: role defaults < config file < environment < command line). `--secure DIR` (or
SKYSEG_ZENOH_SECURE=DIR) gives
the node its identity from DIR (`certs.identity_files`: its node name picks its key), makes
every default endpoint `tls/`, and applies the swarm's access list (`access.access_control` for
`--swarm` and `--followers`: who may put, subscribe and declare what on which key).
"""

from __future__ import annotations

import argparse
import dataclasses

from skyseg_edge.transport.config import ZenohSettings, free_loopback_ports, loopback_endpoint, parse_endpoints
from skyseg_edge.certs import identity_files
from skyseg_edge.transport.access import access_control
from skyseg_edge.transport.keys import FOLLOWER, LEADER, LEADER_ID, node_name

#: Zenoh's conventional port, on loopback only.
DEFAULT_LEADER_PORT = 7447


def _endpoints_argument(text: str) -> tuple[str, ...]:
    try:
        return parse_endpoints(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("zenoh")
    group.add_argument("--listen", type=_endpoints_argument, help="endpoints to listen on, comma-separated")
    group.add_argument("--connect", type=_endpoints_argument, help="endpoints to connect to, comma-separated")
    group.add_argument("--zenoh-config", help="a JSON5 Zenoh configuration file")
    group.add_argument("--zenoh-mode", choices=["peer", "client", "router"], help="Zenoh mode (default peer)")
    group.add_argument("--secure", metavar="DIR",
                       help="mutual TLS with this node's identity from DIR (`skyseg-edge certs`): every "
                            "endpoint tls/, only nodes of the swarm's CA admitted, each held to its role's "
                            "keys by the access list (default: plain TCP, no access control)")


def zenoh_settings(args: argparse.Namespace, role: str, identity: str | None = None) -> ZenohSettings:
    """The node's Zenoh settings: role defaults < config file < environment < command line.

    The role defaults (module docstring) apply only where no config file decides. Secure, the
    node's identity is its node name's, or `identity`'s (the replayer's: `certs.REPLAYER`)."""
    settings = ZenohSettings.from_env().with_overrides(
        mode=args.zenoh_mode, listen=args.listen, connect=args.connect, config_file=args.zenoh_config,
    )
    protocol = "tcp"
    identity_dir = getattr(args, "secure", None) or settings.identity_dir
    if identity_dir:
        node = identity or node_name(role, getattr(args, "id", LEADER_ID) if role == FOLLOWER else LEADER_ID)
        settings = dataclasses.replace(settings, tls=identity_files(identity_dir, node),
                                       access_control=access_control(args.swarm, args.followers))
        protocol = "tls"
    if settings.config_file is not None:
        return settings
    leader_endpoint = (loopback_endpoint(DEFAULT_LEADER_PORT, protocol),)
    if role == LEADER:
        return dataclasses.replace(settings, listen=settings.listen if settings.listen is not None else leader_endpoint)
    return dataclasses.replace(settings, connect=settings.connect if settings.connect is not None else leader_endpoint)


class LocalSwarmEndpoints:
    """The endpoints of a swarm of processes on this machine: the leader listens on a free
    loopback port, the followers connect to it and listen on any free loopback port (`tls/`
    endpoints for a secure swarm)."""

    def __init__(self, secure: bool = False) -> None:
        self.leader_port = free_loopback_ports(1)[0]
        self.protocol = "tls" if secure else "tcp"

    def arguments(self, role: str) -> list[str]:
        """The `--listen` / `--connect` options of a node of `role`."""
        leader_endpoint = loopback_endpoint(self.leader_port, self.protocol)
        if role == LEADER:
            return ["--listen", leader_endpoint]
        if role == FOLLOWER:
            return ["--connect", leader_endpoint, "--listen", loopback_endpoint(0, self.protocol)]
        raise ValueError(f"unknown role {role!r}")
