"""argparse types and option groups shared by the commands. Torch-free, so that `--help` stays fast."""

from __future__ import annotations

import argparse
import math
from typing import Callable


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (not nan, not inf)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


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
    parser.add_argument("--followers", type=non_negative_int, default=3,
                        help="followers to wait for (default: %(default)s)")
    parser.add_argument("--frames", type=positive_int, default=20, help="frames to fly (default: %(default)s)")
    parser.add_argument("--out", default="runs/latest", help="output folder (default: %(default)s)")
    parser.add_argument("--wait-s", type=positive_float, default=120.0,
                        help="seconds to wait for the followers at the start (default: %(default)s)")
    parser.add_argument("--no-pictures", action="store_true", help="write no per-frame pictures")
