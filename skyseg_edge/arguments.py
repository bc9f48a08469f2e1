"""argparse types, option groups and the two failure types shared by the commands. Torch-free,
so that `--help` stays fast.

How a command fails (`cli.main` maps both to one `error:` line; a traceback only with `-v`):

- `UsageError`: a bad option value found after parsing (a folder that cannot be written, a
  file that does not exist): exit code 2, like argparse's own errors, before anything loads;
- `CommandError`: an expected failure at run time (a port in use, a checkpoint that cannot be
  read, a configuration Zenoh refuses): exit code 1.
"""

from __future__ import annotations

import argparse
import math
from typing import Callable


class UsageError(Exception):
    """A bad value of `option`: `message` says what is wrong and what is allowed (exit code 2)."""

    def __init__(self, option: str, message: str):
        super().__init__(f"argument {option}: {message}")
        self.option = option


class CommandError(Exception):
    """An expected failure at run time, said in one line (exit code 1)."""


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
