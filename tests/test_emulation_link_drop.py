"""Whole-message drop on the emulated link (`--link ...,drop=P`): parser, seeded draws, airtime."""

from __future__ import annotations

import math

import pytest

from skyseg_edge.emulation.link import LinkModel, LinkProfile, Sharing, parse_link_profile
from skyseg_edge.emulation.radio import Radio

RESULT_BYTES = 1_440_000


def test_parse_drop_as_a_fraction_or_a_percentage():
    assert parse_link_profile("rate=24mbit,drop=0.05").drop == pytest.approx(0.05)
    assert parse_link_profile("rate=24mbit,drop=5%").drop == pytest.approx(0.05)
    changed = parse_link_profile("ideal,drop=0.05")
    assert (changed.drop, changed.loss, changed.rate_bit_s) == (0.05, 0.0, math.inf)
    assert parse_link_profile("wifi-a2a,loss=1%,drop=2%").loss == pytest.approx(0.01)
    assert parse_link_profile("ideal").drop == 0.0
    assert parse_link_profile("rate=1mbit,drop=1").drop == 1.0


@pytest.mark.parametrize(("text", "message"), [
    ("ideal,drop=some", "bad drop 'some'"),
    ("ideal,drop=1.5", r"drop must be in \[0, 1\]"),
    ("ideal,drop=-1%", r"drop must be in \[0, 1\]"),
    ("ideal,drop=0.1,drop=0.2", "given twice"),
])
def test_bad_drops_are_errors(text, message):
    with pytest.raises(ValueError, match=message):
        parse_link_profile(text)


def _draws(seed: int, link: tuple[str, str], n: int, drop: float = 0.3) -> list[bool]:
    links = LinkModel(LinkProfile("t", rate_bit_s=math.inf, drop=drop), seed=seed)
    return [links.drops(*link) for _ in range(n)]


def test_drops_are_reproducible_per_seed_and_link_and_independent_of_other_links():
    link = ("follower-1", "leader")
    assert _draws(7, link, 200) == _draws(7, link, 200)
    assert _draws(7, link, 200) != _draws(8, link, 200)
    assert _draws(7, link, 200) != _draws(7, ("leader", "follower-1"), 200)
    mixed = LinkModel(LinkProfile("t", rate_bit_s=math.inf, drop=0.3), seed=7)
    interleaved = []
    for _ in range(200):
        mixed.drops("follower-2", "leader")
        interleaved.append(mixed.drops(*link))
    assert interleaved == _draws(7, link, 200)


@pytest.mark.parametrize("drop", [0.05, 0.5])
def test_the_drop_rate_is_close_to_p_over_many_messages(drop):
    n = 20_000
    dropped = sum(_draws(3, ("leader", "follower-2"), n, drop))
    assert dropped / n == pytest.approx(drop, abs=4 * math.sqrt(drop * (1 - drop) / n))


def test_no_drop_draws_nothing_and_drop_one_drops_everything():
    assert not any(_draws(0, ("a", "b"), 1000, drop=0.0))
    assert all(_draws(0, ("a", "b"), 1000, drop=1.0))


def test_a_dropped_message_takes_its_airtime_and_is_never_delivered():
    links = LinkModel(parse_link_profile("rate=24mbit,latency=2ms,shared=yes"))
    lost = links.schedule("follower-1", "leader", RESULT_BYTES, 0.0, dropped=True)
    assert lost.dropped and lost.delivery_ms == math.inf and lost.end_ms == pytest.approx(480.0)
    after = links.schedule("follower-1", "leader", RESULT_BYTES, 0.0)
    assert not after.dropped and after.start_ms == pytest.approx(480.0)  # the radio was busy
    assert after.delivery_ms == pytest.approx(960.0 + 2.0)


def test_a_dropped_message_leaves_the_link_stream_as_the_receiver_sees_it():
    """Jitter and retransmissions of the delivered messages are the same at both ends, though the
    receiver never sees the dropped ones."""
    profile = parse_link_profile("rate=24mbit,latency=3ms,jitter=2ms,loss=0.05,shared=no,drop=0.4")
    sender, receiver = Radio("follower-1", profile, seed=11), Radio("leader", profile, seed=11)
    delivered = 0
    for i in range(60):
        sent = sender.transmit("leader", 30_000, 100.0 * i)
        if sent.dropped:
            continue
        delivered += 1
        got = receiver.receive("follower-1", 30_000, sent.start_ms)
        assert got.retransmitted_fragments == sent.retransmitted_fragments
        assert got.delivery_ms == pytest.approx(sent.delivery_ms)
    assert 0 < delivered < 60


def test_radio_transmit_without_drop_is_send():
    profile = LinkProfile("t", rate_bit_s=24e6, latency_ms=2.0, sharing=Sharing.RADIO)
    a, b = Radio("leader", profile), Radio("leader", profile)
    for i in range(5):
        transfer = a.transmit("follower-1", 1000 * (i + 1), 0.0)
        assert not transfer.dropped and transfer.start_ms == b.send("follower-1", 1000 * (i + 1), 0.0)
