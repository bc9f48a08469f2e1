"""CPU throttling per process: a fixed compute thread count (torch and OpenCV) and optional core pinning.

Every UAV process of a local swarm computes on the same host. Giving each a fixed share of the
cores keeps one process from slowing the others unpredictably (DESIGN section 7):
`spread_processes` splits the cores the launcher may use into one `CpuShare` per process, the
launcher passes each to its child (`CpuShare.to_argument`, `thread_environment`), and the child
applies it first thing (`apply_cpu_share`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

#: Environment variables read by the OpenMP / BLAS runtimes torch and numpy may load; set in a
#: child's environment so that no library starts more threads than the child's share.
THREAD_ENVIRONMENT_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class CpuShare:
    """The cores one process may run on (empty: not pinned) and its compute thread count."""

    threads: int
    cores: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.threads < 1:
            raise ValueError(f"a process needs at least 1 thread, got {self.threads}")

    def to_argument(self) -> str:
        """`--cores` value for a child process: e.g. `0,1` (pinned) or `` (not pinned)."""
        return ",".join(str(core) for core in self.cores)


def available_cores() -> list[int]:
    """The cores this process may run on."""
    return sorted(os.sched_getaffinity(0))


def parse_cores(text: str) -> tuple[int, ...]:
    """Cores from `0,1,4-7`; the empty string means none."""
    cores: list[int] = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        first, sep, last = item.partition("-")
        if not first.isdigit() or (sep and not last.isdigit()):
            raise ValueError(f"bad core list {text!r}: expected numbers and ranges such as 0,1,4-7")
        cores.extend(range(int(first), int(last) + 1) if sep else [int(first)])
    if len(set(cores)) != len(cores):
        raise ValueError(f"core list {text!r} names a core twice")
    return tuple(cores)


def spread_processes(count: int, cores: Sequence[int] | None = None) -> list[CpuShare]:
    """Split `cores` (default: all available) among `count` processes.

    With at least as many cores as processes, each process gets its own contiguous block (the
    first blocks one core larger when the cores don't divide evenly) and one thread per core.
    With fewer cores, processes take the cores round-robin, one thread each, several per core.
    """
    if count < 1:
        raise ValueError(f"need at least 1 process, got {count}")
    pool = list(available_cores() if cores is None else cores)
    if not pool:
        raise ValueError("no cores to spread the processes over")
    if count > len(pool):
        return [CpuShare(threads=1, cores=(pool[index % len(pool)],)) for index in range(count)]
    base, extra = divmod(len(pool), count)
    shares: list[CpuShare] = []
    first = 0
    for index in range(count):
        size = base + (1 if index < extra else 0)
        shares.append(CpuShare(threads=size, cores=tuple(pool[first : first + size])))
        first += size
    return shares


def thread_environment(threads: int) -> dict[str, str]:
    """Environment entries that cap the threading runtimes of a child process at `threads`."""
    return {name: str(threads) for name in THREAD_ENVIRONMENT_VARIABLES}


def pin_to_cores(cores: Sequence[int]) -> None:
    """Pin this process's thread (and every thread it starts later) to `cores`; none: all."""
    if cores:
        os.sched_setaffinity(0, cores)


def set_compute_threads(threads: int) -> None:
    """What `--threads` means in every command: torch's and OpenCV's compute threads of this
    process. torch and OpenCV are imported here, so that the emulation package itself needs
    neither."""
    import cv2
    import torch

    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)


def apply_cpu_share(share: CpuShare) -> None:
    """Pin this process to `share.cores` (if any) and fix its compute threads."""
    pin_to_cores(share.cores)
    set_compute_threads(share.threads)
