"""A stand-in for zenohd: one Zenoh session in router mode, opened by the project's transport.

The namespace runner starts it for a compose service whose image is `eclipse/zenoh`, with that
service's command, so it takes the zenohd options a compose file uses:

    python -m skyseg_edge.netns.router --config deploy/zenoh/router.json5
    python -m skyseg_edge.netns.router --listen tcp/10.77.0.10:7447 --no-multicast-scouting

It is the same Zenoh release as zenohd (the eclipse-zenoh package is pinned to the image's tag),
without zenohd's plugins and admin space, which the swarm does not use. Multicast scouting and
shared memory are off as in every session of the project. It prints one `ready` line with its
listen endpoints, then runs until SIGINT or SIGTERM and closes its session.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from skyseg_edge.transport import ZenohSettings, open_session, stop_on_signals


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m skyseg_edge.netns.router",
                                     description="a Zenoh router for the namespace swarm (zenohd's options)")
    parser.add_argument("-c", "--config", help="a JSON5 Zenoh configuration file")
    parser.add_argument("-l", "--listen", action="append", metavar="ENDPOINT",
                        help="an endpoint to listen on (repeatable); replaces the file's")
    parser.add_argument("-e", "--connect", action="append", metavar="ENDPOINT",
                        help="an endpoint to connect to (repeatable); replaces the file's")
    parser.add_argument("--no-multicast-scouting", action="store_true",
                        help="accepted for zenohd compatibility: multicast scouting is always off here")
    return parser


def router_settings(args: argparse.Namespace) -> ZenohSettings:
    return ZenohSettings(mode="router", config_file=args.config, listen=args.listen, connect=args.connect)


def main(argv: Sequence[str] | None = None) -> int:
    settings = router_settings(build_parser().parse_args(argv))
    with stop_on_signals() as stop:
        try:
            endpoints = settings.to_zenoh_config().get_json("listen/endpoints")
            session = open_session(settings)
        except (ValueError, ConnectionError) as error:
            print(f"router: {error}", file=sys.stderr)
            return 1
        try:
            print(f"ready {endpoints}", flush=True)
            while not stop.wait(0.5):
                pass
        finally:
            session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
