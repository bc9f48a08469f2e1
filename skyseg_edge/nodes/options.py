"""Command-line options of the node processes: Zenoh endpoints and the frame loop's timing.

Embedded default topology (no router): the leader listens on `tcp/127.0.0.1:7447`; followers
listen on a free loopback port and connect to the leader; gossip scouting tells followers about
each other, so BN statistics go follower to follower directly. Deployments override endpoints
with `--listen` / `--connect`, a JSON5 file (`--zenoh-config`) or the SKYSEG_ZENOH_* variables
(precedence: defaults < config file < environment < command line).
"""

from __future__ import annotations

import argparse
import dataclasses

from skyseg_edge.transport import ZenohSettings, loopback_endpoint

#: Zenoh's conventional port, on loopback only.
DEFAULT_LEADER_PORT = 7447
DEFAULT_DEADLINE_MS = 20_000.0
DEFAULT_PEER_WAIT_MS = 5_000.0


def _endpoints(text: str) -> tuple[str, ...]:
    endpoints = tuple(part.strip() for part in text.split(",") if part.strip())
    for endpoint in endpoints:
        if "/" not in endpoint:
            raise argparse.ArgumentTypeError(f"{endpoint!r} is not an endpoint like tcp/127.0.0.1:7447")
    return endpoints


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("zenoh")
    group.add_argument("--listen", type=_endpoints, help="endpoints to listen on, comma-separated")
    group.add_argument("--connect", type=_endpoints, help="endpoints to connect to, comma-separated")
    group.add_argument("--zenoh-config", help="a JSON5 Zenoh configuration file")
    group.add_argument("--zenoh-mode", choices=["peer", "client", "router"], help="Zenoh mode (default peer)")


def zenoh_settings(args: argparse.Namespace, role: str) -> ZenohSettings:
    """The node's Zenoh settings: role defaults < config file < environment < command line.

    The role defaults (module docstring) apply only where no config file decides."""
    settings = ZenohSettings.from_env().with_overrides(
        mode=args.zenoh_mode, listen=args.listen, connect=args.connect, config_file=args.zenoh_config,
    )
    if settings.config_file is not None:
        return settings
    leader_endpoint = (loopback_endpoint(DEFAULT_LEADER_PORT),)
    if role == "leader":
        return dataclasses.replace(settings, listen=settings.listen if settings.listen is not None else leader_endpoint)
    return dataclasses.replace(settings, connect=settings.connect if settings.connect is not None else leader_endpoint)


def add_timing_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("timing")
    group.add_argument("--deadline-ms", type=float, default=DEFAULT_DEADLINE_MS,
                       help="wall ms the leader waits for a frame's results before fusing what arrived "
                            "(default: %(default)s)")
    group.add_argument("--peer-wait-ms", type=float, default=DEFAULT_PEER_WAIT_MS,
                       help="wall ms a follower waits for its peers' BN statistics of its previous frame "
                            "before it starts the next (default: %(default)s)")
