"""argparse types, option groups and the two failure types shared by the commands, and the
options that mean the same in every command (`--json PATH`, `--threads`, `--log-level`, old
spellings that still work). Torch-free, so that `--help` stays fast.

How a command fails (`cli.main` maps both to one `error:` line; a traceback only with `-v`,
`--log-level debug`):

- `UsageError`: a bad option value found after parsing (a folder that cannot be written, a
  file that does not exist): exit code 2, like argparse's own errors, before anything loads;
- `CommandError`: an expected failure at run time (a port in use, a checkpoint that cannot be
  read, a configuration Zenoh refuses): exit code 1.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Callable

from skyseg_edge.atomic import write_text_atomic

#: The `--json` path that means standard output.
STDOUT = "-"

#: What `--threads N` means in every command (`emulation.set_compute_threads` applies it).
THREADS_HELP = "compute threads of this process: torch's and OpenCV's"
#: What `--dataset SPEC` takes in every command (`data.open_dataset` parses it).
DATASET_HELP = "synthetic[:SEED[:N]], districts[:SEED[:N]], sdd:PATH or floodnet:PATH"
#: `--log-level` values, most verbose first; `-v` is `--log-level debug`.
LOG_LEVELS = ("debug", "info", "warning", "error")
DEFAULT_LOG_LEVEL = "warning"


class UsageError(Exception):
    """A bad value of `option`: `message` says what is wrong and what is allowed (exit code 2)."""

    def __init__(self, option: str, message: str):
        super().__init__(f"argument {option}: {message}")
        self.option = option


class CommandError(Exception):
    """An expected failure at run time, said in one line (exit code 1)."""


class DeprecatedSpelling(argparse.Action):
    """An old spelling of an option: stores what the new one would and says on stderr what to
    write instead (`add_deprecated_spelling`)."""

    def __init__(self, option_strings, dest, *, replacement: str, **kwargs):
        super().__init__(option_strings, dest, **kwargs)
        self.replacement = replacement

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"{parser.prog}: warning: {option_string} is deprecated; write {self.replacement}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_deprecated_spelling(parser, old: str, replacement: str, *, dest: str, **kwargs) -> None:
    """`old` keeps working as the option `replacement` that took its place (same `dest`, the
    `type` given), hidden from --help, with a deprecation note on stderr when it is used."""
    parser.add_argument(old, dest=dest, action=DeprecatedSpelling, replacement=replacement,
                        default=argparse.SUPPRESS, help=argparse.SUPPRESS, **kwargs)


def _checked_number(convert: Callable[[str], float], accepts: Callable[[float], bool],
                   expected: str) -> Callable[[str], float]:
    """An argparse type: `convert(text)` if `accepts` it, else one error saying what is expected."""

    def parse(text: str) -> float:
        try:
            value = convert(text)
        except ValueError:
            value = None
        if value is None or not accepts(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    return parse


positive_int = _checked_number(int, lambda value: value >= 1, "a positive integer")
non_negative_int = _checked_number(int, lambda value: value >= 0, "an integer >= 0")
#: A finite number > 0: not nan, not inf (a deadline or a wait).
positive_float = _checked_number(float, lambda value: math.isfinite(value) and value > 0, "a finite number > 0")


def torch_device_name(text: str) -> str:
    """argparse type of `--torch-device`: `cpu`, `cuda` or `cuda:N` (whether this torch can use
    it is checked when the command runs: `models.torch_device`)."""
    kind, sep, index = text.strip().lower().partition(":")
    if kind == "cpu" and not sep or kind == "cuda" and (not sep or index.isdigit()):
        return f"{kind}{sep}{int(index) if index else ''}"
    raise argparse.ArgumentTypeError(f"expected cpu, cuda or cuda:N, got {text!r}")


def size_type(min_side: int = 1) -> Callable[[str], tuple[int, int]]:
    """argparse type: 'WIDTHxHEIGHT' (as the paper writes sizes, e.g. '600x400') -> (height, width),
    both sides at least `min_side` pixels."""

    def parse(text: str) -> tuple[int, int]:
        parts = text.lower().split("x")
        if len(parts) != 2 or not all(part.strip().isdigit() for part in parts):
            raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 600x400, got {text!r}")
        width, height = (int(part) for part in parts)
        if min(width, height) < min_side:
            raise argparse.ArgumentTypeError(f"size {text!r} must be at least {min_side}x{min_side}")
        return height, width

    return parse


def add_mission_size_arguments(parser: argparse.ArgumentParser) -> None:
    """How big a mission is and where it goes: the options of `leader` and of `swarm`."""
    parser.add_argument("--frames", type=positive_int, default=20, help="frames to fly (default: %(default)s)")
    parser.add_argument("--out", default="runs/latest", help="output folder (default: %(default)s)")
    parser.add_argument("--wait-s", type=positive_float, default=120.0,
                        help="seconds to wait for the followers at the start (default: %(default)s)")
    parser.add_argument("--no-pictures", action="store_true", help="write no per-frame pictures")


def add_log_level_arguments(parser: argparse.ArgumentParser) -> None:
    """`--log-level LEVEL` and its short form for debug, `-v` / `--verbose`: taken by the program
    and by every command (after the command, it wins). Unset, `args.log_level` is absent
    (`log_level(args)` gives the default)."""
    parser.add_argument("--log-level", type=str.lower, choices=LOG_LEVELS, default=argparse.SUPPRESS,
                        help=f"how much the program logs on stderr (default {DEFAULT_LOG_LEVEL}); debug also "
                             "prints the traceback of a failure")
    parser.add_argument("-v", "--verbose", dest="log_level", action="store_const", const="debug",
                        default=argparse.SUPPRESS, help="--log-level debug")


def log_level(args: argparse.Namespace) -> str:
    """The `--log-level` of a parsed command line (`add_log_level_arguments`)."""
    return getattr(args, "log_level", DEFAULT_LOG_LEVEL)


def add_json_argument(parser: argparse.ArgumentParser, what: str, *, default: str | None = None,
                      bare: bool = False) -> None:
    """`--json PATH`, the same in every command: write `what` as JSON to PATH (its folder is
    created), or to standard output for `-` (`write_json_output`). `bare`: a `--json` without a
    path, once a flag of the command, still works as `--json -`, with a deprecation note."""
    if bare:
        parser.add_argument("--json", nargs="?", action=_BareJson, default=default, metavar="PATH",
                            help=f"write {what} as JSON to PATH ({STDOUT}: standard output)")
    else:
        parser.add_argument("--json", default=default, metavar="PATH",
                            help=f"write {what} as JSON to PATH ({STDOUT}: standard output)")


class _BareJson(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        if values is None:
            print(f"{parser.prog}: warning: --json without a path is deprecated; write --json {STDOUT}",
                  file=sys.stderr)
        setattr(namespace, self.dest, STDOUT if values is None else values)


def write_json_output(target: str, value: object, *, allow_nan: bool = True) -> None:
    """`value` as indented JSON to the `--json` target: the file (complete or absent; its folder
    is created), or standard output for `-`."""
    text = json.dumps(value, indent=2, allow_nan=allow_nan) + "\n"
    if target == STDOUT:
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    Path(target).parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(target, text)
