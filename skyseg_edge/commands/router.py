"""Run a Zenoh router for a swarm that has no zenohd: one session in router mode.

It takes the zenohd options a compose file uses, so the namespace runner starts it for an
`eclipse/zenoh` service with that service's command:

  skyseg-edge router --config deploy/zenoh/router.json5
  skyseg-edge router --listen tcp/10.77.0.10:7447 --no-multicast-scouting

It prints one `ready [ENDPOINTS]` line with its listen endpoints, then runs until SIGINT or
SIGTERM and closes its session (exit 0); a config it cannot use is reported with exit 1.
"""

from __future__ import annotations

import argparse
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


def router_settings(args: argparse.Namespace):
    """The router's ZenohSettings: router mode, the file and endpoints of the command line."""
    from skyseg_edge.transport import ZenohSettings

    return ZenohSettings(mode="router", config_file=args.config, listen=args.listen, connect=args.connect)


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
