"""The `skyseg-edge` command line.

Each subcommand lives in its own module under `skyseg_edge.commands` and exposes `HELP` (one
line), `add_arguments(parser)` and `run(args) -> int`. Heavy imports (torch, zenoh) happen inside
`run`, so `skyseg-edge --help` stays fast. `args._parser` is this whole parser, for a command
that checks other command lines (`deploy netns up` checks every service's).
"""

from __future__ import annotations

import argparse
import importlib

from skyseg_edge import __version__

#: Subcommands in the order `--help` lists them; each is `skyseg_edge.commands.<module>`.
COMMANDS: dict[str, str] = {
    "swarm": "swarm",
    "leader": "leader",
    "follower": "follower",
    "models": "models",
    "scenes": "scenes",
    "train": "train",
    "eval": "eval",
    "deploy": "deploy",
    "router": "router",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="skyseg-edge",
        description=(
            "SkySeg collaborative UAV semantic segmentation as a distributed edge runtime: "
            "one process per UAV, talking over Eclipse Zenoh."
        ),
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(f"skyseg_edge.commands.{module_name}")
        doc = (module.__doc__ or module.HELP).strip()
        sub = subparsers.add_parser(
            name,
            help=module.HELP,
            description=doc,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(sub)
        sub.set_defaults(_run=module.run)
    parser.set_defaults(_parser=parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130
