"""One byzantine follower: what a faulty follower with a valid identity shares in place of its
BN statistics (the evaluation's byzantine table, docs/evaluation.md).

The follower adapts with its own statistics and refines its cell honestly; only the statistics
it sends its peers are wrong, in one of three ways, each a valid payload (finite fp16, the
model's layout, non-negative variances):

    extreme    every mean and every variance the largest finite fp16 value (65504)
    sign-flip  its measured means negated, its variances as measured
    stale      its statistics of the first frame it shared, replayed every frame after
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from skyseg_edge.pipeline import BnStatistics

ATTACKS = ("extreme", "sign-flip", "stale")

#: Largest finite fp16: the farthest value a BN-stat payload can carry.
_FLOAT16_MAX = np.finfo(np.float16).max


def byzantine_statistics(attack: str) -> Callable[[BnStatistics], BnStatistics]:
    """What a follower under `attack` shares, given the statistics it measured (one per frame,
    in order; `stale` remembers the first)."""
    if attack == "extreme":
        return lambda stats: dataclasses.replace(stats, means=np.full_like(stats.means, _FLOAT16_MAX),
                                                 variances=np.full_like(stats.variances, _FLOAT16_MAX))
    if attack == "sign-flip":
        return lambda stats: dataclasses.replace(stats, means=-stats.means)
    if attack == "stale":
        first: list[BnStatistics] = []

        def replay(stats: BnStatistics) -> BnStatistics:
            if not first:
                first.append(stats)
            return first[0]

        return replay
    raise ValueError(f"unknown attack {attack!r}; choose one of {', '.join(ATTACKS)}")
