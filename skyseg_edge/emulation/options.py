"""The emulation's command-line options, the same for every node command and the swarm launcher."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from skyseg_edge.arguments import THREADS_HELP, add_deprecated_spelling, positive_int
from skyseg_edge.emulation.clock import Pace
from skyseg_edge.emulation.device import DEFAULT_DEVICE, DEVICE_PROFILES, DeviceProfile, get_device_profile
from skyseg_edge.emulation.link import DEFAULT_LINK, LINK_PROFILES, LinkProfile, parse_link_profile
from skyseg_edge.emulation.throttle import available_cores, parse_cores

_Parsed = TypeVar("_Parsed")


def _argument_type(parse: Callable[[str], _Parsed]) -> Callable[[str], _Parsed]:
    """An argparse type that shows the parser's own error message."""

    def parse_argument(text: str) -> _Parsed:
        try:
            return parse(text)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None

    parse_argument.__name__ = parse.__name__
    return parse_argument


def _cores_here(text: str) -> tuple[int, ...]:
    """`--cores`: a core list of which every core is one this process may run on."""
    cores = parse_cores(text)
    missing = sorted(set(cores) - set(available_cores()))
    if missing:
        raise ValueError(f"no core {', '.join(map(str, missing))} here; this process may use {available_cores()}")
    return cores


def add_emulation_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("emulation")
    group.add_argument(
        "--board",
        type=_argument_type(get_device_profile),
        default=get_device_profile(DEFAULT_DEVICE),
        metavar="NAME",
        help=(
            f"emulated onboard computer, whose clock the device times follow: {', '.join(DEVICE_PROFILES)} "
            f"(default {DEFAULT_DEVICE}; host: device time = wall time). Where the models compute is --torch-device"
        ),
    )
    # The name of --board until 0.1: read by every ML user as a torch device.
    add_deprecated_spelling(group, "--device", "--board", dest="board", type=_argument_type(get_device_profile))
    group.add_argument(
        "--link",
        type=_argument_type(parse_link_profile),
        default=parse_link_profile(DEFAULT_LINK),
        metavar="PROFILE",
        help=(
            f"radio link: {', '.join(LINK_PROFILES)}, or e.g. rate=24mbit,latency=2ms,jitter=1ms,loss=0.01,drop=0,shared=yes "
            f"(default {DEFAULT_LINK})"
        ),
    )
    group.add_argument(
        "--link-seed", type=int, default=0, metavar="N", help="seed of the link's jitter and loss (default 0)"
    )
    group.add_argument(
        "--pace",
        type=Pace,
        choices=list(Pace),
        default=Pace.OFF,
        help=("realtime: every stage lasts at least its device time and every message its modelled transit "
              "on the wall clock, so deadlines and waits meet the radio's speeds (default off). If the host "
              "cannot keep up (overruns in the summary), run fewer processes per core (--cores), or a slower "
              "--board profile such as tx2-maxq"),
    )
    group.add_argument("--threads", type=positive_int, metavar="N", help=THREADS_HELP)
    group.add_argument(
        "--cores", type=_argument_type(_cores_here), default=(), metavar="LIST", help="pin to cores, e.g. 0,1"
    )


@dataclass(frozen=True)
class EmulationSettings:
    device: DeviceProfile
    link: LinkProfile
    link_seed: int
    pace: Pace
    threads: int | None
    cores: tuple[int, ...]

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> EmulationSettings:
        return cls(args.board, args.link, args.link_seed, args.pace, args.threads, args.cores)
