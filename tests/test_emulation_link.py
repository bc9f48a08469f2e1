"""The link model: profiles, the custom-profile parser and hand-computed schedules."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skyseg_edge.emulation.link import (
    LINK_PROFILES,
    LinkModel,
    LinkProfile,
    Sharing,
    parse_link_profile,
)

RESULT_BYTES = 1_440_000
BNSTATS_BYTES = 71_488
RATE_24_MBIT_S = 24e6
#: 1,440,000 B * 8 / 24 Mbit/s
RESULT_AIRTIME_24_MBIT_MS = 480.0


def profile(**fields) -> LinkProfile:
    return LinkProfile(name="test", **{"rate_bit_s": RATE_24_MBIT_S, **fields})


def test_three_results_on_a_shared_channel_finish_one_after_another():
    links = LinkModel(profile(latency_ms=2.0, sharing=Sharing.SWARM))
    deliveries = [links.schedule(f"follower-{i}", "leader", RESULT_BYTES, 0.0).delivery_ms for i in (1, 2, 3)]
    assert deliveries == pytest.approx([480.0 + 2.0, 960.0 + 2.0, 1440.0 + 2.0])


def test_half_duplex_radio_serialises_messages_into_one_receiver():
    links = LinkModel(parse_link_profile("rate=24mbit,latency=2ms,shared=yes"))
    transfers = [links.schedule(f"follower-{i}", "leader", RESULT_BYTES, 0.0) for i in (1, 2, 3)]
    assert [t.end_ms for t in transfers] == pytest.approx([480.0, 960.0, 1440.0])
    assert [t.queueing_ms for t in transfers] == pytest.approx([0.0, 480.0, 960.0])


def test_half_duplex_radio_lets_disjoint_pairs_send_at_once():
    links = LinkModel(profile(sharing=Sharing.RADIO))
    first = links.schedule("follower-1", "leader", RESULT_BYTES, 0.0)
    other_pair = links.schedule("follower-2", "follower-3", BNSTATS_BYTES, 0.0)
    assert first.start_ms == other_pair.start_ms == 0.0


def test_half_duplex_radio_makes_one_sender_send_one_message_at_a_time():
    links = LinkModel(profile(sharing=Sharing.RADIO))
    result = links.schedule("follower-1", "leader", RESULT_BYTES, 0.0)
    bnstats = links.schedule("follower-1", "follower-2", BNSTATS_BYTES, 0.0)
    assert bnstats.start_ms == pytest.approx(result.end_ms)
    assert bnstats.end_ms == pytest.approx(480.0 + BNSTATS_BYTES * 8 / RATE_24_MBIT_S * 1000)


def test_unshared_links_are_independent():
    links = LinkModel(parse_link_profile("rate=24mbit,shared=no"))
    deliveries = [links.schedule(f"follower-{i}", "leader", RESULT_BYTES, 0.0).delivery_ms for i in (1, 2, 3)]
    assert deliveries == pytest.approx([RESULT_AIRTIME_24_MBIT_MS] * 3)


def test_a_message_queues_behind_earlier_ones_on_its_link_and_not_after_idle():
    links = LinkModel(profile(latency_ms=5.0, sharing=Sharing.LINK))
    first = links.schedule("a", "b", RESULT_BYTES, 0.0)
    queued = links.schedule("a", "b", BNSTATS_BYTES, 100.0)
    after_idle = links.schedule("a", "b", BNSTATS_BYTES, 2000.0)
    bnstats_airtime_ms = BNSTATS_BYTES * 8 / RATE_24_MBIT_S * 1000
    assert (first.start_ms, first.delivery_ms) == pytest.approx((0.0, 485.0))
    assert (queued.start_ms, queued.delivery_ms) == pytest.approx((480.0, 480.0 + bnstats_airtime_ms + 5.0))
    assert (after_idle.start_ms, after_idle.delivery_ms) == pytest.approx((2000.0, 2000.0 + bnstats_airtime_ms + 5.0))


def test_ideal_link_delivers_at_the_send_time():
    links = LinkModel(LINK_PROFILES["ideal"])
    transfers = [links.schedule(f"follower-{i}", "leader", RESULT_BYTES, 546.9) for i in (1, 2, 3)]
    assert all(t.delivery_ms == 546.9 and t.airtime_ms == 0.0 for t in transfers)


def test_jitter_never_reorders_a_link_and_is_reproducible_from_the_seed():
    jittery = profile(rate_bit_s=1e9, latency_ms=10.0, jitter_ms=10.0, sharing=Sharing.LINK)

    def deliveries(seed: int) -> list[float]:
        links = LinkModel(jittery, seed=seed)
        return [links.schedule("a", "b", 1000, float(send_ms)).delivery_ms for send_ms in range(0, 200, 2)]

    first = deliveries(seed=7)
    assert first == sorted(first)
    assert first == deliveries(seed=7)
    assert first != deliveries(seed=8)
    previous_ms = 0.0
    for send_ms, delivery_ms in zip(range(0, 200, 2), first):
        # latency +- jitter after the 8 us airtime, or held back behind the previous delivery
        assert send_ms <= delivery_ms <= max(previous_ms, send_ms + 0.008 + 20.0) + 1e-9
        previous_ms = delivery_ms


def test_a_links_random_stream_does_not_depend_on_other_links():
    lossy = profile(loss=0.05, latency_ms=3.0, jitter_ms=2.0, sharing=Sharing.LINK)
    alone = LinkModel(lossy, seed=1)
    mixed = LinkModel(lossy, seed=1)
    mixed.schedule("c", "d", RESULT_BYTES, 0.0)
    assert alone.schedule("a", "b", RESULT_BYTES, 0.0) == mixed.schedule("a", "b", RESULT_BYTES, 0.0)


def test_loss_costs_retransmission_time_not_data():
    loss = 0.1
    links = LinkModel(profile(loss=loss, sharing=Sharing.LINK), seed=3)
    fragments = math.ceil(RESULT_BYTES / 1500)
    transfers = [links.schedule("a", "b", RESULT_BYTES, 10_000.0 * i) for i in range(200)]
    mean_retransmissions = sum(t.retransmitted_fragments for t in transfers) / len(transfers)
    # Each fragment is sent until it gets through: expected resends per fragment p / (1 - p).
    assert mean_retransmissions == pytest.approx(fragments * loss / (1 - loss), rel=0.03)
    for t in transfers:
        assert t.nbytes == RESULT_BYTES
        expected_ms = (RESULT_BYTES + t.retransmitted_fragments * RESULT_BYTES / fragments) * 8 / RATE_24_MBIT_S * 1000
        assert t.airtime_ms == pytest.approx(expected_ms)


def test_an_empty_message_takes_no_airtime_but_the_latency():
    links = LinkModel(profile(latency_ms=2.0, loss=0.5))
    transfer = links.schedule("a", "b", 0, 10.0)
    assert (transfer.airtime_ms, transfer.delivery_ms, transfer.retransmitted_fragments) == (0.0, 12.0, 0)


@settings(max_examples=60, deadline=None)
@given(
    sharing=st.sampled_from(list(Sharing)),
    messages=st.lists(
        st.tuples(st.integers(0, 3), st.integers(0, 3), st.integers(0, 200_000), st.floats(0, 50)),
        min_size=1,
        max_size=25,
    ),
)
def test_schedule_invariants(sharing, messages):
    """Starts never precede sends, links deliver FIFO, a transmitter never carries two messages at once."""
    links = LinkModel(profile(latency_ms=2.0, jitter_ms=2.0, loss=0.02, sharing=sharing), seed=5)
    send_ms = 0.0
    transfers = []
    for src, dst, nbytes, gap_ms in messages:
        if src == dst:
            continue
        send_ms += gap_ms
        transfers.append(links.schedule(f"n{src}", f"n{dst}", nbytes, send_ms))
    by_link: dict[tuple[str, str], list[float]] = {}
    for t in transfers:
        assert t.start_ms >= t.send_ms and t.end_ms >= t.start_ms and t.delivery_ms >= t.end_ms
        by_link.setdefault((t.src, t.dst), []).append(t.delivery_ms)
    assert all(deliveries == sorted(deliveries) for deliveries in by_link.values())

    def transmitters(t):
        if sharing is Sharing.SWARM:
            return {"swarm"}
        return {t.src, t.dst} if sharing is Sharing.RADIO else {(t.src, t.dst)}

    for i, a in enumerate(transfers):
        for b in transfers[i + 1 :]:
            if transmitters(a) & transmitters(b) and a.airtime_ms > 0 and b.airtime_ms > 0:
                assert b.start_ms >= a.end_ms - 1e-9


def test_wifi_profiles_cite_their_sources_and_share_the_radio():
    for name in ("wifi-a2g-300m", "wifi-a2a"):
        wifi = LINK_PROFILES[name]
        assert wifi.sharing is Sharing.RADIO and wifi.source
    assert LINK_PROFILES["wifi-a2g-300m"].rate_bit_s == 12e6
    assert "Yanmaz" in LINK_PROFILES["wifi-a2g-300m"].source


def test_parse_custom_profile():
    parsed = parse_link_profile("rate=24mbit,latency=2ms,jitter=1ms,loss=0.01,shared=yes")
    assert (parsed.rate_bit_s, parsed.latency_ms, parsed.jitter_ms, parsed.loss) == (24e6, 2.0, 1.0, 0.01)
    assert parsed.sharing is Sharing.RADIO
    assert parse_link_profile("rate=500kbit,latency=1.5s,shared=no").sharing is Sharing.LINK
    assert parse_link_profile("rate=1gbit,latency=250us").latency_ms == pytest.approx(0.25)
    assert parse_link_profile("rate=1e6bit,shared=swarm").sharing is Sharing.SWARM
    assert parse_link_profile("rate=24mbit,loss=2%").loss == pytest.approx(0.02)
    assert parse_link_profile("rate=24Mbit").sharing is Sharing.RADIO  # shared by default


def test_parse_named_profile_with_changes():
    assert parse_link_profile("wifi-a2a") is LINK_PROFILES["wifi-a2a"]
    changed = parse_link_profile("wifi-a2g-300m,loss=0.05,shared=no")
    assert (changed.rate_bit_s, changed.loss, changed.sharing) == (12e6, 0.05, Sharing.LINK)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("rate=24mbit,,latency=2ms", "empty item"),
        ("wifi-5g", "unknown link profile 'wifi-5g'"),
        ("latency=2ms", "needs a rate"),
        ("rate=24", "bad rate '24'"),
        ("rate=24mbps", "bad rate '24mbps'"),
        ("rate=fast", "bad rate"),
        ("rate=24mbit,latency=2", "bad latency"),
        ("rate=24mbit,speed=3", "key one of rate, latency"),
        ("rate=24mbit,rate=12mbit", "given twice"),
        ("rate=24mbit,shared=maybe", "expected one of yes, no, swarm"),
        ("rate=24mbit,loss=lots", "bad loss"),
        ("rate=24mbit,loss=1.5", "loss must be in [0, 1)"),
        ("rate=24mbit,latency=1ms,jitter=2ms", "jitter must be in [0, latency]"),
        ("rate=0mbit", "rate must be positive"),
        ("rate=24mbit,fragment=1.5k", "bad fragment"),
    ],
)
def test_parse_errors_say_what_is_wrong(text, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        parse_link_profile(text)


def test_schedule_rejects_a_self_link_and_negative_sizes():
    links = LinkModel(profile())
    with pytest.raises(ValueError, match="two different nodes"):
        links.schedule("a", "a", 10, 0.0)
    with pytest.raises(ValueError, match=">= 0 bytes"):
        links.schedule("a", "b", -1, 0.0)


def test_the_senders_radio_start_carries_its_contention_to_the_receiving_process():
    """Each process has its own model; the receiver learns of the sender's busy radio from the message."""
    sender = LinkModel(profile(sharing=Sharing.RADIO))
    receiver = LinkModel(profile(sharing=Sharing.RADIO))
    sender.schedule("follower-1", "leader", RESULT_BYTES, 0.0)
    sent = sender.schedule("follower-1", "follower-2", BNSTATS_BYTES, 0.0)
    received = receiver.schedule("follower-1", "follower-2", BNSTATS_BYTES, sent.send_ms, not_before_ms=sent.start_ms)
    assert received.start_ms == pytest.approx(RESULT_AIRTIME_24_MBIT_MS)
    assert received.transit_ms == pytest.approx(sent.end_ms)  # queueing at the sender counts in the transit


def test_a_message_stamped_far_ahead_does_not_hold_the_link_for_good():
    links = LinkModel(LinkProfile(name="x", rate_bit_s=8e6, sharing=Sharing.LINK), seed=0)
    links.schedule("leader", "follower-1", 1_000, 1e308)  # a wrong stamp
    real = links.schedule("leader", "follower-1", 1_000, 100.0)
    assert real.start_ms == 100.0 and real.delivery_ms == pytest.approx(101.0)
    queued = links.schedule("leader", "follower-1", 1_000, 100.0)
    assert queued.start_ms == pytest.approx(101.0), "a real backlog still queues"
