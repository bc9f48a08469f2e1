"""The star BN topology (adapt/star.py, pipeline.FollowerTeam, nodes/bn_hub.py): the leader's
mean of the others' statistics, its weight in a follower's bank, the adaptation it gives against
all-to-all's within the stated tolerance, the gate at the leader, and the hub's checks."""

import numpy as np
import pytest
import torch

from skyseg_edge.adapt import BnStatistics, PeerStatsBank
from skyseg_edge.adapt.bn import record_bn_statistics
from skyseg_edge.adapt.star import enter_aggregate, mean_of_others
from skyseg_edge.config import MissionConfig
from skyseg_edge.data import FLOODNET_CLASSES
from skyseg_edge.models import Checkpoint, create
from skyseg_edge.nodes.bn_hub import BnHub
from skyseg_edge.pipeline import FollowerModel, FollowerTeam
from skyseg_edge.protocol import BnStats, DecodeError


def _stats(*means: float, variances: tuple[float, ...] | None = None) -> BnStatistics:
    variances = variances if variances is not None else tuple(1.0 for _ in means)
    return BnStatistics(np.array(means, dtype=np.float16), np.array(variances, dtype=np.float16), "layout")


def test_the_leader_returns_each_participant_the_mean_of_the_others():
    """Three contributions of two channels. Follower 1 gets the mean of 2 and 3: (3, 5) and
    variances (2, 3); follower 3 that of 1 and 2: (1.5, 3.5). Wrong readings give other numbers:
    the receiver's own in the mean (follower 1: (2, 4)), the sum ((6, 10))."""
    contributions = {1: _stats(0.0, 2.0, variances=(1.0, 1.0)), 2: _stats(3.0, 5.0, variances=(1.0, 2.0)),
                     3: _stats(3.0, 5.0, variances=(3.0, 4.0))}
    contributors, aggregate = mean_of_others(contributions, 1)
    assert contributors == (2, 3)
    np.testing.assert_array_equal(aggregate.means, np.array([3.0, 5.0], dtype=np.float16))
    np.testing.assert_array_equal(aggregate.variances, np.array([2.0, 3.0], dtype=np.float16))
    assert aggregate.means.dtype == np.float16 and aggregate.fingerprint == "layout"
    contributors, aggregate = mean_of_others(contributions, 3)
    assert contributors == (1, 2)
    np.testing.assert_array_equal(aggregate.means, np.array([1.5, 3.5], dtype=np.float16))


def test_three_others_give_their_mean_not_their_median():
    contributions = {1: _stats(9.0), 2: _stats(0.0, variances=(1.0,)), 3: _stats(3.0, variances=(2.0,)),
                     4: _stats(9.0, variances=(6.0,))}
    _, aggregate = mean_of_others(contributions, 1)
    assert (aggregate.means[0], aggregate.variances[0]) == (np.float16(4.0), np.float16(3.0))  # median: 3, 2


def test_a_lone_contributor_gets_nothing_and_a_non_participant_gets_everyones_mean():
    assert mean_of_others({2: _stats(1.0)}, 2) is None
    contributors, aggregate = mean_of_others({2: _stats(1.0), 3: _stats(2.0)}, 1)
    assert contributors == (2, 3) and aggregate.means[0] == np.float16(1.5)


def test_the_aggregate_counts_once_per_contributor_in_the_bank():
    """A follower with two peers takes mean(local, m, m): all-to-all's mean(local, s2, s3)."""
    bank = PeerStatsBank()
    aggregate = _stats(4.0)
    enter_aggregate(bank, 7, (2, 3), aggregate)
    peers = bank.for_frame(8)
    assert [peer for peer, _ in peers] == [2, 3] and all(stats is aggregate for _, stats in peers)
    assert bank.has(2, 7) and bank.has(3, 7) and not bank.has(1, 7)


@pytest.fixture(scope="module")
def follower_checkpoint():
    torch.manual_seed(0)
    model = create("deeplabv3plus-mobilenetv2", len(FLOODNET_CLASSES))
    stats = record_bn_statistics(model, [torch.randn(1, 3, 96, 128) for _ in range(2)])
    return model.state_dict(), stats


def _team(follower_checkpoint, topology: str, **options) -> FollowerTeam:
    state, stats = follower_checkpoint
    followers = {}
    for follower_id in (1, 2, 3):
        model = create("deeplabv3plus-mobilenetv2", len(FLOODNET_CLASSES))
        model.load_state_dict(state)
        checkpoint = Checkpoint(model=model.eval(), model_name="deeplabv3plus-mobilenetv2",
                                num_classes=len(FLOODNET_CLASSES), class_names=FLOODNET_CLASSES, norm_stats=stats)
        followers[follower_id] = FollowerModel(checkpoint, adapt=True)
    return FollowerTeam(followers, topology=topology, **options)


def _shifted_captures(frame_id: int) -> dict[int, np.ndarray]:
    """Each follower's capture of a frame: a brightening stream (a weather coming in), its own noise."""
    rng = np.random.default_rng([frame_id, 11])
    return {follower_id: np.clip(rng.normal(90 + 12 * frame_id + 10 * follower_id, 40, (96, 128, 3)), 0, 255)
            .astype(np.uint8) for follower_id in (1, 2, 3)}


#: The star's tolerance against all-to-all (docs/algorithms.md): the leader's mean travels in
#: fp16, so each follower's running statistics differ by its rounding only: running means within
#: 1e-3 of the source standard deviation, running variances within 1e-3 relative.
MEAN_TOLERANCE_SD = 1e-3
VARIANCE_TOLERANCE = 1e-3


def test_the_star_adapts_as_all_to_all_within_the_fp16_rounding_of_the_mean(follower_checkpoint):
    torch.set_num_threads(1)
    teams = {topology: _team(follower_checkpoint, topology) for topology in ("all-to-all", "star")}
    outputs = {topology: [] for topology in teams}
    for frame_id in range(4):
        for topology, team in teams.items():
            outputs[topology].append(team.refine(frame_id, _shifted_captures(frame_id)))
    source_means, source_variances = teams["star"].followers[1].bn.source_statistics()
    source_sd = np.sqrt(source_variances + 1e-5)
    for follower_id in (1, 2, 3):
        means_a, variances_a = teams["all-to-all"].followers[follower_id].bn.running_statistics()
        means_s, variances_s = teams["star"].followers[follower_id].bn.running_statistics()
        moved = np.abs(means_a - source_means) / source_sd
        assert moved.max() > 100 * MEAN_TOLERANCE_SD, "the stream must move the statistics"
        assert (np.abs(means_s - means_a) / source_sd).max() <= MEAN_TOLERANCE_SD
        assert (np.abs(variances_s - variances_a) / (variances_a + 1e-5)).max() <= VARIANCE_TOLERANCE
    agreement = [(a[i].labels == s[i].labels).mean() for a, s in zip(outputs["all-to-all"], outputs["star"])
                 for i in a]
    assert min(agreement) >= 0.999


def test_the_leaders_gate_refuses_a_follower_once_and_its_peers_adapt_without_it(follower_checkpoint):
    """Follower 3 shares extreme statistics: in the star the leader's gate refuses them once per
    frame (all-to-all: once per receiver), and followers 1 and 2 adapt as with the honest pair."""
    def extreme(stats: BnStatistics) -> BnStatistics:
        return BnStatistics(np.full_like(stats.means, 6e4), stats.variances, stats.fingerprint)

    star = _team(follower_checkpoint, "star", gate=True, tamper={3: extreme})
    pair = _team(follower_checkpoint, "star", gate=True)
    for frame_id in range(3):
        captures = _shifted_captures(frame_id)
        star.refine(frame_id, captures)
        pair.refine(frame_id, {i: captures[i] for i in (1, 2)})
    assert star.refused == {"implausible": 3}
    for follower_id in (1, 2):
        np.testing.assert_array_equal(star.followers[follower_id].bn.running_statistics()[0],
                                      pair.followers[follower_id].bn.running_statistics()[0])


def test_the_star_takes_the_mean_only():
    with pytest.raises(ValueError, match="star aggregates at the leader with the mean"):
        MissionConfig(bn_topology="star", bn_aggregation="median")
    with pytest.raises(ValueError, match="unknown BN topology"):
        MissionConfig(bn_topology="ring")


def _contribution(frame_id: int, sender_id: int, means=(0.5, 0.5)) -> BnStats:
    return BnStats(frame_id=frame_id, sender_id=sender_id, layout_fingerprint="layout",
                   means=np.array(means, dtype=np.float16), variances=np.ones(2, dtype=np.float16))


def test_the_hub_takes_statistics_only_from_a_frames_participants_while_it_gathers():
    hub = BnHub(None, MissionConfig(followers=4), bn_fingerprint="layout", bn_channels=2, gate=None, wait_s=5.0)
    hub.expect(3, (1, 2, 3))
    hub._admit(_contribution(3, 2))
    with pytest.raises(DecodeError) as refused:
        hub._admit(_contribution(3, 4))
    assert refused.value.reason == "sender_id"
    with pytest.raises(DecodeError) as refused:
        hub._admit(_contribution(2, 1))
    assert refused.value.reason == "frame_id"
    with pytest.raises(DecodeError) as refused:
        hub._admit(_contribution(3, 5))
    assert refused.value.reason == "sender_id"  # not even a member
    hub.expect(4, (1,))  # a lone participant shares with nobody: nothing gathered
    with pytest.raises(DecodeError):
        hub._admit(_contribution(4, 1))
