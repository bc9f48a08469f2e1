"""The BN gate (adapt/gate.py): its distance, checked against numbers worked by hand, and what it
refuses (replays, copies, implausible statistics) and lets through (duplicates, honest ones)."""

import math

import numpy as np
import pytest

from skyseg_edge.adapt.gate import (
    IMPLAUSIBLE,
    PLAUSIBLE_DISTANCE,
    REPLAY_MEMORY,
    REPLAYED,
    BnGate,
    layer_distances,
    statistics_distance,
)

#: Two layers: 2 channels, then 1.
CHANNELS = (2, 1)
SOURCE_MEANS = np.array([0.0, 1.0, -2.0], dtype=np.float32)
SOURCE_VARIANCES = np.array([4.0, 1.0, 0.25], dtype=np.float32)


def test_layer_distances_are_the_rms_of_standardised_shifts_and_log_variance_ratios():
    """Layer 1: means (2, 1) vs (0, 1) with variances 4, 1: z = (1, 0); variances (4e, 1) give
    r = (1, 0): sqrt(((1 + 1) + 0) / 2) = 1. Layer 2: mean -1 vs -2 with variance 0.25: z = 2;
    variance 0.25: r = 0; distance 2. Wrong readings give other numbers: z with the variance
    instead of the standard deviation (layer 2: 4), one mean over all channels (sqrt(6/3))."""
    means = np.array([2.0, 1.0, -1.0], dtype=np.float32)
    variances = np.array([4.0 * math.e, 1.0, 0.25], dtype=np.float32)
    distances = layer_distances(means, variances, SOURCE_MEANS, SOURCE_VARIANCES, CHANNELS)
    np.testing.assert_allclose(distances, [1.0, 2.0], rtol=1e-4)  # eps = 1e-5 in the variances
    assert statistics_distance(means, variances, SOURCE_MEANS, SOURCE_VARIANCES, CHANNELS) == pytest.approx(2.0, rel=1e-4)


def test_the_source_statistics_themselves_lie_at_distance_zero():
    assert statistics_distance(SOURCE_MEANS, SOURCE_VARIANCES, SOURCE_MEANS, SOURCE_VARIANCES, CHANNELS) == 0.0


def payload(shift: float) -> tuple[np.ndarray, np.ndarray]:
    """fp16 statistics a little off the source ones, distinct for each shift."""
    return (SOURCE_MEANS + shift).astype(np.float16), SOURCE_VARIANCES.astype(np.float16)


def gate() -> BnGate:
    return BnGate(SOURCE_MEANS, SOURCE_VARIANCES, CHANNELS, bound=3.0)


def test_a_replay_of_a_peers_earlier_statistics_is_refused_a_duplicate_is_not():
    screen = gate()
    first = payload(0.1)
    assert screen.screen(3, 0, *first) is None
    assert screen.screen(3, 0, *first) is None, "the same frame again is a duplicate delivery"
    assert screen.screen(3, 1, *payload(0.2)) is None
    assert screen.screen(3, 2, *first) == REPLAYED
    assert screen.screen(2, 2, *first) == REPLAYED, "another peer's copy"
    for frame in range(3, 3 + REPLAY_MEMORY - 1):  # the replay kept up is not pushed out
        assert screen.screen(3, 2 * frame, *first) == REPLAYED
        assert screen.screen(2, frame, *payload(0.5 + 0.001 * frame)) is None
    assert screen.screen(3, 10_000, *first) == REPLAYED


def test_the_replay_memory_is_bounded():
    screen = gate()
    first = payload(0.0)
    assert screen.screen(1, 0, *first) is None
    for frame in range(1, REPLAY_MEMORY + 1):
        assert screen.screen(1, frame, *payload(0.001 * frame)) is None
    assert screen.screen(1, REPLAY_MEMORY + 1, *first) is None, "forgotten after REPLAY_MEMORY newer ones"


def test_statistics_beyond_the_bound_are_refused_and_not_remembered():
    screen = gate()
    extreme = (np.full(3, 65504, np.float16), np.full(3, 65504, np.float16))
    assert screen.screen(3, 0, *extreme) == IMPLAUSIBLE
    assert screen.screen(3, 1, *extreme) == IMPLAUSIBLE, "refused again as implausible, not as a replay"
    # Layer 2 at z = 2.9 passes a bound of 3; z = 3.1 does not.
    means = SOURCE_MEANS.copy()
    means[2] += 2.9 * 0.5
    assert screen.screen(1, 0, means.astype(np.float16), SOURCE_VARIANCES.astype(np.float16)) is None
    means[2] = SOURCE_MEANS[2] + 3.1 * 0.5
    assert screen.screen(1, 1, means.astype(np.float16), SOURCE_VARIANCES.astype(np.float16)) == IMPLAUSIBLE
    nan = (np.full(3, np.nan, np.float16), SOURCE_VARIANCES.astype(np.float16))
    assert screen.screen(1, 2, *nan) == IMPLAUSIBLE


def test_clear_forgets_every_payload():
    screen = gate()
    first = payload(0.3)
    assert screen.screen(2, 0, *first) is None
    screen.clear()
    assert screen.screen(2, 5, *first) is None


def test_the_shipped_bound_is_set():
    assert PLAUSIBLE_DISTANCE > 1.0
