"""Run a Zenoh router for a swarm that has no zenohd: one session in router mode.

It takes the zenohd options a compose file uses, so the namespace runner starts it for an
`eclipse/zenoh` service with that service's command:

  skyseg-edge router --config deploy/zenoh/router.json5
  skyseg-edge router --listen tcp/10.77.0.10:7447 --no-multicast-scouting

It prints one `ready [ENDPOINTS]` line with its listen endpoints, then runs until SIGINT or
SIGTERM and closes its session (exit 0); a config it cannot use is reported with exit 1. With
SKYSEG_ZENOH_SECURE=DIR it flies mutual TLS with DIR's router identity (`router_settings`);
the access list is the config file's (deploy/zenoh/router.json5).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

HELP = "run a Zenoh router (zenohd's options) for a swarm without zenohd"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-c", "--config", help="a JSON5 Zenoh configuration file")
    parser.add_argument("-l", "--listen", action="append", metavar="ENDPOINT",
                        help="an endpoint to listen on (repeatable); replaces the file's")
    parser.add_argument("-e", "--connect", action="append", metavar="ENDPOINT",
                        help="an endpoint to connect to (repeatable); replaces the file's")
    parser.add_argument("--no-multicast-scouting", action="store_true",
                        help="accepted for zenohd compatibility: multicast scouting is always off here")


def router_settings(args: argparse.Namespace, environ=os.environ):
    """The router's ZenohSettings: router mode, the file and endpoints of the command line.

    With SKYSEG_ZENOH_SECURE=DIR, mutual TLS with the router's identity from DIR
    (`certs.identity_files(DIR, "router")`) in place of the file's TLS files: zenohd reads its
    certificates from its config file, at paths of its container, which the namespace runner
    does not have; it maps this variable's folder instead (docs/deployment.md)."""
    from skyseg_edge.certs import ROUTER, identity_files
    from skyseg_edge.transport import ZenohSettings
    from skyseg_edge.transport.config import ENV_SECURE

    settings = ZenohSettings(mode="router", config_file=args.config, listen=args.listen, connect=args.connect)
    identity_dir = environ.get(ENV_SECURE, "").strip()
    if identity_dir:
        settings = dataclasses.replace(settings, tls=identity_files(identity_dir, ROUTER))
    return settings


def run(args: argparse.Namespace) -> int:
    from skyseg_edge.transport import stop_on_signals
    from skyseg_edge.transport.router import serve_router

    with stop_on_signals() as stop:
        try:
            serve_router(router_settings(args), stop, on_ready=lambda endpoints: print(f"ready {endpoints}", flush=True))
        except (ValueError, ConnectionError) as error:
            print(f"router: {error}", file=sys.stderr)
            return 1
    return 0
