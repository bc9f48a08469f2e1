"""The busy fraction of a node's radio channels (`emulation/airtime.py`, `Radio.busy`)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from skyseg_edge.emulation.airtime import MAX_INTERVALS_PER_CHANNEL, AirtimeLog, busy_fraction, busy_ms
from skyseg_edge.emulation.link import LINK_PROFILES, Sharing
from skyseg_edge.emulation.radio import Radio

#: A result of the paper's size: 1,440,000 data bytes (the header left out).
RESULT_BYTES = 1_440_000


def test_busy_time_is_the_union_of_the_transmissions_inside_the_window_over_the_windows_length():
    intervals = [(50.0, 150.0), (120.0, 180.0), (250.0, 400.0)]
    # Inside [100, 300]: [100, 180] (two overlapping messages count once) and [250, 300].
    assert busy_ms(intervals, 100.0, 300.0) == pytest.approx(130.0)
    # Over the window's 200 ms: neither the air time (310 ms), nor the clipped sum (160 ms), nor
    # the span from the first start to the last end (350 ms).
    assert busy_fraction(intervals, 100.0, 300.0) == pytest.approx(0.65)
    assert busy_fraction(intervals, 400.0, 500.0) == 0.0
    assert busy_fraction(intervals, 300.0, 300.0) == 0.0
    assert busy_fraction([(0.0, 1000.0)], 100.0, 300.0) == 1.0


def test_the_leaders_radio_is_busy_with_both_results_and_each_link_with_its_own():
    """Two results reach the leader at once over wifi-a2a (24 Mbit/s, one half-duplex radio per
    node): 480 ms of air each, one after the other on the leader's radio."""
    leader = Radio("leader", LINK_PROFILES["wifi-a2a"])
    for follower in ("follower-1", "follower-2"):
        leader.receive(follower, RESULT_BYTES, 0.0)
    busy = leader.busy(0.0, 1920.0)
    assert busy["link_profile"] == "wifi-a2a" and busy["window_device_ms"] == 1920.0
    fractions = {c["channel"]: c["busy_fraction"] for c in busy["channels"]}
    assert fractions == pytest.approx({"follower-1->leader": 0.25, "follower-2->leader": 0.25, "radio leader": 0.5})
    # The next window starts where this one ended: the results are in neither.
    assert all(c["busy_ms"] == 0.0 for c in leader.busy(1920.0, 2000.0)["channels"])


@pytest.mark.parametrize("sharing, shared", [(Sharing.LINK, []), (Sharing.SWARM, ["swarm channel"])])
def test_the_shared_channel_follows_the_profiles_sharing(sharing, shared):
    radio = Radio("leader", replace(LINK_PROFILES["wifi-a2a"], sharing=sharing))
    radio.send("follower-1", RESULT_BYTES, 0.0)
    channels = [c["channel"] for c in radio.busy(0.0, 960.0)["channels"]]
    assert channels == ["leader->follower-1", *shared]


def test_an_ideal_link_is_never_busy_and_the_log_stays_bounded():
    radio = Radio("leader", LINK_PROFILES["ideal"])
    radio.receive("follower-1", RESULT_BYTES, 0.0)
    assert radio.busy(0.0, 100.0)["channels"] == []
    log = AirtimeLog()
    for n in range(MAX_INTERVALS_PER_CHANNEL + 10):
        log.record(["follower-1->leader"], float(n), n + 0.5)
    assert log.window(0.0, 10.0)[0]["busy_ms"] == 0.0  # the oldest were forgotten
