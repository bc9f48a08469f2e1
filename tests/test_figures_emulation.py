"""What the device-clock transit of a message covers across processes (docs/emulation.md): the
receiver's queueing, airtime and latency, not the sender's own queueing, which reaches the
receiver's clock through the stamp; and which wall times include pacing sleeps."""

from __future__ import annotations

import pytest

from skyseg_edge.emulation import DeviceClock, FrameTimes
from skyseg_edge.emulation.clock import Pace
from skyseg_edge.emulation.device import DEVICE_PROFILES
from skyseg_edge.emulation.link import LinkProfile, Sharing
from skyseg_edge.emulation.radio import Radio

RESULT_BYTES = 1_440_000
BN_BYTES = 71_488
#: At 24 Mbit/s: 1,440,000 B take 480 ms, 71,488 B 23.829 ms.
RESULT_AIRTIME_MS = 480.0
BN_AIRTIME_MS = BN_BYTES * 8 / 24e6 * 1000


def profile():
    return LinkProfile(name="test", rate_bit_s=24e6, latency_ms=2.0, sharing=Sharing.RADIO)


def test_the_senders_queueing_is_in_the_stamp_not_in_the_transit():
    sender, receiver = Radio("follower-1", profile()), Radio("follower-2", profile())
    # The follower sends its result to the leader, then its BN stats to a peer, both at 100 ms.
    assert sender.send("leader", RESULT_BYTES, 100.0) == 100.0
    stamp = sender.send("follower-2", BN_BYTES, 100.0)
    assert stamp == pytest.approx(100.0 + RESULT_AIRTIME_MS)  # queued behind the result
    got = receiver.receive("follower-1", BN_BYTES, stamp)
    transit_ms = got.delivery_ms - stamp                           # the record's transit figure
    assert transit_ms == pytest.approx(BN_AIRTIME_MS + 2.0)        # airtime + latency only
    assert got.delivery_ms - 100.0 == pytest.approx(RESULT_AIRTIME_MS + BN_AIRTIME_MS + 2.0)
    clock = DeviceClock(DEVICE_PROFILES["tx2-maxn"])
    assert clock.receive(got.delivery_ms) == pytest.approx(got.delivery_ms)


def test_the_receivers_queueing_is_in_the_transit():
    leader = Radio("leader", profile())
    first = leader.receive("follower-1", RESULT_BYTES, 0.0)
    second = leader.receive("follower-2", RESULT_BYTES, 0.0)
    assert first.delivery_ms == pytest.approx(RESULT_AIRTIME_MS + 2.0)
    assert second.delivery_ms - 0.0 == pytest.approx(2 * RESULT_AIRTIME_MS + 2.0)
    assert second.queueing_ms == pytest.approx(RESULT_AIRTIME_MS)


def test_pacing_sleeps_are_outside_a_stages_wall_time_and_inside_a_span():
    slept = []
    clock = DeviceClock(DEVICE_PROFILES["tx2-maxn"], pace=Pace.REALTIME, sleep_s=slept.append)
    times = FrameTimes()
    with clock.stage("selection", times, device_ms=50.0):
        pass
    assert slept == [pytest.approx((50.0 - times.stages["selection"].wall_ms) / 1000)]
    assert times.stages["selection"].wall_ms < 50.0 and times.stages["selection"].device_ms == 50.0
    assert clock.now_ms() == 50.0
    unpaced = DeviceClock(DEVICE_PROFILES["tx2-maxn"], sleep_s=slept.append)
    unpaced.advance(1.0, device_ms=50.0)
    assert len(slept) == 1
