"""`--preset paper|fast`: one switch for the choices that make a swarm faster than the paper's.

    preset  --wire    --bn-topology  --pipeline (the leader's)
    paper   paper     all-to-all     off          the paper's format and exchange: its figures exactly
    fast    compact   star           on           docs/benchmarks.md has what it buys

A preset gives these options their values unless the command line or the mission file gives
one: the command line wins over the file, the file over the preset, the preset over the
built-in defaults (which are the paper preset's). Every node of a swarm takes `--preset`; the
launcher passes the resolved options on to its children.
"""

from __future__ import annotations

import argparse

from skyseg_edge.config import ALL_TO_ALL, STAR
from skyseg_edge.protocol import COMPACT_WIRE, PAPER_WIRE

PAPER = "paper"
FAST = "fast"
#: Each preset's option values, by argparse `dest`.
PRESETS: dict[str, dict[str, object]] = {
    PAPER: {"wire": PAPER_WIRE, "bn_topology": ALL_TO_ALL, "pipeline": False},
    FAST: {"wire": COMPACT_WIRE, "bn_topology": STAR, "pipeline": True},
}


def add_preset_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", choices=tuple(PRESETS), default=PAPER,
                        help="paper: the paper's result wire and BN exchange, no pipelining; fast: --wire compact "
                             "--bn-topology star --pipeline; an option given explicitly wins (default: %(default)s)")


def preset_defaults(name: str) -> dict[str, object]:
    """The option values (by `dest`) preset `name` gives."""
    return dict(PRESETS[name])
