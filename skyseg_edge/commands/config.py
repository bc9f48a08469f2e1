"""Show the options a command would run with: its mission file merged with its command line.

    skyseg-edge config show --config mission.toml
    skyseg-edge config show follower --config mission.toml --id 2 --corruption snow

prints every option of `swarm` (or of the command named first) with its value, as a mission file:
the command line over the file over the defaults (`skyseg_edge.mission_file`). The output read
back with `--config` gives the same values.
"""

from __future__ import annotations

import argparse

from skyseg_edge.mission_file import FILE_COMMANDS

HELP = "show the merged options of a mission (file, command line, defaults)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=["show"], help="show: print the merged options as TOML")
    parser.add_argument("options", nargs=argparse.REMAINDER, metavar="[COMMAND] ...",
                        help=f"the command ({', '.join(FILE_COMMANDS)}; default swarm) and its options, "
                             "e.g. leader --config mission.toml --frames 5")


def run(args: argparse.Namespace) -> int:
    from skyseg_edge.mission_file import format_mission, parse_with_mission_file

    options = list(args.options)
    command = options.pop(0) if options and options[0] in FILE_COMMANDS else "swarm"
    merged = parse_with_mission_file(args._parser, [command, *options])
    print(format_mission(merged._command_parser, merged), end="")
    return 0
