"""The star BN topology (`--bn-topology star`): the leader aggregates, each follower sends one
payload and receives one, whatever the swarm's size.

In the paper's all-to-all exchange each participant of frame t sends its statistics s_j to every
other participant, and follower i adapts frame t + 1 with (`adapt.bn`, the mean rule)

    aggregate_i = mean(local_i, s_j for every other participant j)
                = (local_i + n_i * mean_j(s_j)) / (1 + n_i)

In the star each participant sends s_j once, to the leader, which screens it with the BN gate
(`adapt.gate`, the aggregation point of issue "authenticated swarm") and returns to each
participant i the mean of the others' admitted statistics, m_i = mean_j(s_j), with their n_i ids
(`protocol.BnAggregate`). The follower enters m_i into its memory bank once per contributor, so
its BN layers take the same mean over (local_i, m_i x n_i) as over (local_i, s_j ...):
all-to-all's aggregate but for m_i's rounding to fp16 on the wire (the payload's precision; a
relative 2^-11 at most per channel, then scaled by n_i / (1 + n_i) and the update rate alpha).
docs/algorithms.md has the measured difference. The coordinate-wise median does not decompose
this way (it needs every contribution beside the local one), so the star takes the mean only.

A follower's BN bytes per frame: 71,488 out and 71,488 in (the paper's model), against
71,488 x (N - 1) each way in all-to-all; the swarm's: 2 N x 71,488 against N (N - 1) x 71,488.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from skyseg_edge.adapt.bn import FLOAT16_MAX, BnStatistics, PeerStatsBank


def mean_of_others(contributions: Mapping[int, BnStatistics],
                   receiver: int) -> tuple[tuple[int, ...], BnStatistics] | None:
    """What the leader returns to participant `receiver`: the ids of the other contributors
    (ascending) and the mean of their statistics, taken in float32 and rounded to the payload's
    float16; None if no other participant contributed."""
    others = sorted(sender for sender in contributions if sender != receiver)
    if not others:
        return None
    means = np.mean([contributions[sender].means.astype(np.float32) for sender in others], axis=0)
    variances = np.mean([contributions[sender].variances.astype(np.float32) for sender in others], axis=0)
    fingerprint = contributions[others[0]].fingerprint
    return tuple(others), BnStatistics(
        means=np.clip(means, -FLOAT16_MAX, FLOAT16_MAX).astype(np.float16),
        variances=np.clip(variances, 0.0, FLOAT16_MAX).astype(np.float16),
        fingerprint=fingerprint,
    )


def enter_aggregate(bank: PeerStatsBank, frame_id: int, contributors: Iterable[int],
                    aggregate: BnStatistics) -> None:
    """Put the leader's mean of frame `frame_id` into a follower's memory bank once per
    contributor, so the follower's mean rule weighs it as that many peers (module docstring)."""
    for contributor in contributors:
        bank.put(contributor, frame_id, aggregate)
