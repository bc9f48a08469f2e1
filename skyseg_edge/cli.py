"""The `skyseg-edge` command line.

Each subcommand lives in its own module under `skyseg_edge.commands` and exposes `HELP` (one
line), `add_arguments(parser)` and `run(args) -> int`. Heavy imports (torch, zenoh) happen inside
`run`, so `skyseg-edge --help` stays fast. `args._parser` is this whole parser, for a command
that checks other command lines (`deploy netns up` checks every service's).

How a command ends, in one place (`main`):

| exit code | when | stderr |
| --- | --- | --- |
| 0 | it did its work | |
| 1 | a failure at run time (`CommandError`, or anything unexpected) | one `error:` line |
| 2 | a bad option value (argparse, or `UsageError` after parsing) | one `PROG: error: argument ...` line |
| 128 + N | stopped by signal N (130: Ctrl-C; a node's graceful stop on a first signal exits 0) | |

An unexpected exception is one line `error: <type>: <message> (run with -v for the traceback)`;
with `--log-level debug` (`-v`, before or after the command) every failure propagates and Python
prints the traceback. `main` sets up the log of every command at its `--log-level` (stderr).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys

from skyseg_edge import __version__
from skyseg_edge.arguments import CommandError, UsageError, add_log_level_arguments, log_level
from skyseg_edge.mission_file import parse_with_mission_file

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
    "certs": "certs",
    "config": "config",
    "replay": "replay",
    "report": "report",
}


class OneLineErrorParser(argparse.ArgumentParser):
    """argparse that answers a bad command line with one line, `PROG: error: MESSAGE`, and exit
    code 2 (no usage block: `PROG --help` shows it)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def one_line(text: str) -> str:
    """`text` on one line: its lines joined, blank ones and indentation dropped (messages of
    libraries can span many)."""
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="skyseg-edge",
        description=(
            "SkySeg collaborative UAV semantic segmentation as a distributed edge runtime: "
            "one process per UAV, talking over Eclipse Zenoh."
        ),
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    add_log_level_arguments(parser)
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
        add_log_level_arguments(sub)
        sub.set_defaults(_run=module.run, _command_parser=sub)
    parser.set_defaults(_parser=parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parse_with_mission_file(parser, argv)
    if args.command is None:
        parser.print_help()
        return 2
    level = log_level(args)
    logging.basicConfig(level=level.upper(), format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    verbose = level == "debug"
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt as interrupt:  # Ctrl-C, or the swarm launcher's Interrupted
        return 128 + getattr(interrupt, "signum", signal.SIGINT)
    except UsageError as error:
        if verbose:
            raise
        args._command_parser.error(one_line(str(error)))
    except CommandError as error:
        if verbose:
            raise
        print(f"error: {one_line(str(error))}", file=sys.stderr)
        return 1
    except Exception as error:
        if verbose:
            raise
        print(f"error: {type(error).__name__}: {one_line(str(error))} (run with -v for the traceback)",
              file=sys.stderr)
        return 1
