"""Link profiles and the link model pinned to hand-computed figures: every unit suffix of the
parser, every bound of a profile, and the schedule's formulas term by term."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skyseg_edge.emulation.link import (
    DEFAULT_FRAGMENT_BYTES,
    DEFAULT_LINK,
    LINK_PROFILES,
    LinkModel,
    LinkProfile,
    Sharing,
    Transfer,
    parse_link_profile,
)


@pytest.mark.parametrize(("text", "bit_s"), [
    ("3bit", 3.0), ("3kbit", 3e3), ("3mbit", 3e6), ("3gbit", 3e9), ("2.5Mbit", 2.5e6), ("4GBIT", 4e9),
    (".5kbit", 500.0), ("1e3bit", 1e3), ("2.kbit", 2e3), ("1E-3gbit", 1e6), (" 7 mbit ", 7e6),
])
def test_every_rate_unit(text, bit_s):
    assert parse_link_profile(f"rate={text}").rate_bit_s == pytest.approx(bit_s, rel=1e-12)


@pytest.mark.parametrize(("text", "ms"), [
    ("1.5s", 1500.0), ("2s", 2000.0), ("3ms", 3.0), ("250us", 0.25), ("0us", 0.0), ("1.5S", 1500.0),
    ("7US", 0.007), ("4Ms", 4.0),
])
def test_every_time_unit_for_latency_and_jitter(text, ms):
    assert parse_link_profile(f"rate=1mbit,latency={text}").latency_ms == pytest.approx(ms, rel=1e-12)
    assert parse_link_profile(f"rate=1mbit,latency=10s,jitter={text}").jitter_ms == pytest.approx(ms, rel=1e-12)


@pytest.mark.parametrize(("text", "loss"), [("0.01", 0.01), ("1%", 0.01), ("0", 0.0), ("0%", 0.0), (" 50% ", 0.5),
                                            ("0.999", 0.999), ("12.5%", 0.125)])
def test_loss_as_a_fraction_or_a_percent(text, loss):
    assert parse_link_profile(f"rate=1mbit,loss={text}").loss == pytest.approx(loss, rel=1e-12)


@pytest.mark.parametrize(("text", "sharing"), [("yes", Sharing.RADIO), ("no", Sharing.LINK),
                                               ("swarm", Sharing.SWARM), ("YES", Sharing.RADIO),
                                               ("Swarm", Sharing.SWARM)])
def test_shared_values(text, sharing):
    assert parse_link_profile(f"rate=1mbit,shared={text}").sharing is sharing


def test_a_custom_profile_has_every_field_and_the_defaults():
    parsed = parse_link_profile("rate=24mbit, latency=2ms ,jitter=1ms,loss=1%,shared=swarm,fragment=512")
    assert parsed == LinkProfile(name="rate=24mbit, latency=2ms ,jitter=1ms,loss=1%,shared=swarm,fragment=512",
                                 rate_bit_s=24e6, latency_ms=2.0, jitter_ms=1.0, loss=0.01,
                                 sharing=Sharing.SWARM, fragment_bytes=512, source="custom")
    bare = parse_link_profile("rate=8kbit")
    assert (bare.latency_ms, bare.jitter_ms, bare.loss, bare.sharing, bare.fragment_bytes) == (
        0.0, 0.0, 0.0, Sharing.RADIO, 1500)
    assert bare.name == "rate=8kbit" and bare.source == "custom"
    assert DEFAULT_FRAGMENT_BYTES == 1500


def test_a_named_profile_with_changes_keeps_the_rest_and_says_what_changed():
    base = LINK_PROFILES["wifi-a2a"]
    changed = parse_link_profile("wifi-a2a,latency=5ms,fragment=9000")
    assert (changed.rate_bit_s, changed.jitter_ms, changed.loss, changed.sharing) == (
        base.rate_bit_s, base.jitter_ms, base.loss, base.sharing)
    assert (changed.latency_ms, changed.fragment_bytes) == (5.0, 9000)
    assert changed.name == "wifi-a2a,latency=5ms,fragment=9000"
    assert changed.source == f"{base.source}; changed: latency, fragment"
    assert parse_link_profile("wifi-a2a,rate=1kbit").rate_bit_s == 1e3
    assert parse_link_profile(" ideal ") is LINK_PROFILES["ideal"]


def test_the_named_profiles_and_their_figures():
    assert DEFAULT_LINK == "ideal" and set(LINK_PROFILES) == {"ideal", "wifi-a2g-300m", "wifi-a2a"}
    ideal = LINK_PROFILES["ideal"]
    assert ideal.rate_bit_s == math.inf and ideal.latency_ms == 0 and ideal.sharing is Sharing.LINK
    for name, rate in (("wifi-a2g-300m", 12e6), ("wifi-a2a", 24e6)):
        wifi = LINK_PROFILES[name]
        assert (wifi.rate_bit_s, wifi.latency_ms, wifi.jitter_ms, wifi.loss) == (rate, 2.0, 1.0, 0.0)
        assert wifi.sharing is Sharing.RADIO and wifi.name == name


@pytest.mark.parametrize("text", ["rate=1mbit,fragment=0", "rate=1mbit,fragment=-3", "rate=1mbit,fragment=",
                                  "rate=1mbit,loss=100%", "rate=1mbit,loss=-0.1", "rate=1mbit,jitter=1us",
                                  "rate=1mbit,shared=", "=1mbit", "rate", "ideal,", "rate=1mbit,latency=-1ms",
                                  "rate=-1mbit", "rate=1mbit extra", "rate=1mbit,loss=1%%"])
def test_invalid_items_are_refused(text):
    with pytest.raises(ValueError):
        parse_link_profile(text)


@pytest.mark.parametrize("fields", [
    {"rate_bit_s": 0}, {"rate_bit_s": -1}, {"rate_bit_s": math.nan}, {"latency_ms": -0.001},
    {"latency_ms": 1.0, "jitter_ms": 1.001}, {"jitter_ms": -0.5, "latency_ms": 1.0}, {"loss": 1.0},
    {"loss": -1e-9}, {"fragment_bytes": 0},
])
def test_profile_bounds(fields):
    with pytest.raises(ValueError, match="link 'x'"):
        LinkProfile(name="x", **{"rate_bit_s": 1e6, **fields})


def test_profile_bounds_are_inclusive_where_they_should_be():
    edge = LinkProfile(name="x", rate_bit_s=1e-9, latency_ms=0.0, jitter_ms=0.0, loss=0.0, fragment_bytes=1)
    assert edge.fragment_bytes == 1
    assert LinkProfile(name="x", rate_bit_s=1.0, latency_ms=2.0, jitter_ms=2.0, loss=0.99).jitter_ms == 2.0


def test_serialisation_time():
    assert LinkProfile(name="x", rate_bit_s=8e3).serialisation_ms(1000) == pytest.approx(1000.0)
    assert LinkProfile(name="x", rate_bit_s=24e6).serialisation_ms(1_440_000) == pytest.approx(480.0)
    assert LinkProfile(name="x", rate_bit_s=math.inf).serialisation_ms(10**9) == 0.0


def test_one_message_term_by_term():
    links = LinkModel(LinkProfile(name="x", rate_bit_s=8e6, latency_ms=3.0, sharing=Sharing.LINK))
    transfer = links.schedule("a", "b", 10_000, 5.0)
    assert transfer == Transfer(src="a", dst="b", nbytes=10_000, send_ms=5.0, start_ms=5.0, airtime_ms=10.0,
                                end_ms=15.0, delivery_ms=18.0, retransmitted_fragments=0)
    assert transfer.queueing_ms == 0.0 and transfer.transit_ms == 13.0
    second = links.schedule("a", "b", 5_000, 6.0)
    assert (second.start_ms, second.end_ms, second.delivery_ms) == (15.0, 20.0, 23.0)
    assert second.queueing_ms == 9.0 and second.transit_ms == 17.0
    later = links.schedule("a", "b", 1_000, 100.0)
    assert (later.start_ms, later.delivery_ms) == (100.0, 104.0)


def test_not_before_delays_the_start_only_when_later_than_the_send():
    links = LinkModel(LinkProfile(name="x", rate_bit_s=8e6, sharing=Sharing.LINK))
    assert links.schedule("a", "b", 1000, 10.0, not_before_ms=4.0).start_ms == 10.0
    assert links.schedule("c", "d", 1000, 10.0, not_before_ms=12.5).start_ms == 12.5
    assert links.schedule("e", "f", 1000, 10.0, not_before_ms=10.0).start_ms == 10.0


def test_which_transmitters_a_message_occupies():
    rate = LinkProfile(name="x", rate_bit_s=8e6)
    for sharing, expected in ((Sharing.LINK, [0.0, 0.0, 0.0, 10.0]),
                              (Sharing.RADIO, [0.0, 10.0, 0.0, 20.0]),
                              (Sharing.SWARM, [0.0, 10.0, 20.0, 30.0])):
        links = LinkModel(LinkProfile(name="x", rate_bit_s=rate.rate_bit_s, sharing=sharing))
        starts = [links.schedule(src, dst, 10_000, 0.0).start_ms
                  for src, dst in (("a", "b"), ("c", "b"), ("d", "e"), ("a", "b"))]
        assert starts == expected, sharing


def test_an_empty_message_leaves_the_transmitter_free():
    links = LinkModel(LinkProfile(name="x", rate_bit_s=8e6, latency_ms=1.0, sharing=Sharing.SWARM))
    empty = links.schedule("a", "b", 0, 2.0)
    assert (empty.airtime_ms, empty.end_ms, empty.delivery_ms) == (0.0, 2.0, 3.0)
    assert links.schedule("c", "d", 8_000, 2.0).start_ms == 2.0


def test_delivery_never_overtakes_the_previous_one_on_the_link():
    links = LinkModel(LinkProfile(name="x", rate_bit_s=math.inf, latency_ms=5.0, jitter_ms=5.0,
                                  sharing=Sharing.LINK), seed=1)
    deliveries = [links.schedule("a", "b", 100, float(t)).delivery_ms for t in np.linspace(0, 2, 40)]
    assert deliveries == sorted(deliveries)
    assert all(0.0 <= d - 0 for d in deliveries)
    fresh = LinkModel(LinkProfile(name="x", rate_bit_s=math.inf, latency_ms=5.0, jitter_ms=5.0,
                                  sharing=Sharing.LINK), seed=1)
    raw = [fresh.schedule("a", "b", 100, 1000.0 * i).delivery_ms - 1000.0 * i for i in range(200)]
    assert min(raw) >= 0.0 and max(raw) <= 10.0 and np.std(raw) > 1.0
    assert abs(np.mean(raw) - 5.0) < 0.6


def test_jitter_and_retransmissions_come_from_the_seeded_stream_of_the_link():
    profile = LinkProfile(name="x", rate_bit_s=8e6, latency_ms=4.0, jitter_ms=2.0, loss=0.3, sharing=Sharing.LINK)
    # An independent draw of the same stream: numpy seeded with (seed, crc32(src), crc32(dst)).
    import zlib
    rng = np.random.default_rng([7, zlib.crc32(b"a"), zlib.crc32(b"b")])
    retransmitted = int(rng.negative_binomial(4, 0.7))
    delay = 4.0 + float(rng.uniform(-2.0, 2.0))
    transfer = LinkModel(profile, seed=7).schedule("a", "b", 6_000, 0.0)
    assert transfer.retransmitted_fragments == retransmitted
    assert transfer.airtime_ms == pytest.approx(8 * (6_000 + retransmitted * 1_500) / 8e6 * 1000)
    assert transfer.delivery_ms == pytest.approx(transfer.end_ms + delay)
    assert LinkModel(profile, seed=8).schedule("a", "b", 6_000, 0.0) != transfer


def test_loss_resends_fragments_of_a_partial_last_fragment_in_proportion():
    profile = LinkProfile(name="x", rate_bit_s=8e3, loss=0.5, fragment_bytes=1000, sharing=Sharing.LINK)
    for seed in range(5):
        transfer = LinkModel(profile, seed=seed).schedule("a", "b", 2_500, 0.0)
        resent = transfer.retransmitted_fragments * 2_500 / 3
        assert transfer.airtime_ms == pytest.approx(2_500 + resent)
    total = sum(LinkModel(profile, seed=s).schedule("a", "b", 2_500, 0.0).retransmitted_fragments
                for s in range(400))
    assert total / 400 == pytest.approx(3.0, rel=0.15)  # negative binomial: n * loss / (1 - loss)
    lossless = LinkModel(LinkProfile(name="x", rate_bit_s=8e3, fragment_bytes=1000), seed=0)
    assert lossless.schedule("a", "b", 2_500, 0.0).retransmitted_fragments == 0


def test_sharing_values_and_frozen_profiles():
    import dataclasses

    assert [s.value for s in Sharing] == ["link", "radio", "swarm"]
    assert Sharing("radio") is Sharing.RADIO and str(Sharing.SWARM) == "swarm"
    plain = LinkProfile(name="x", rate_bit_s=1.0)
    assert plain.source == "" and plain.sharing is Sharing.RADIO
    with pytest.raises(dataclasses.FrozenInstanceError):
        plain.loss = 0.5  # type: ignore[misc]


@pytest.mark.parametrize(("fields", "message"), [
    ({"rate_bit_s": 0}, "link 'x': rate must be positive, got 0 bit/s"),
    ({"latency_ms": -1.0}, "link 'x': latency must be >= 0, got -1.0 ms"),
    ({"latency_ms": 1.0, "jitter_ms": 2.0},
     "link 'x': jitter must be in [0, latency], got jitter 2.0 ms with latency 1.0 ms "
     "(the delay latency +- jitter must stay >= 0)"),
    ({"loss": 1.0}, "link 'x': loss must be in [0, 1), got 1.0"),
    ({"fragment_bytes": 0}, "link 'x': fragment size must be >= 1 byte, got 0"),
])
def test_profile_errors_say_exactly_what_is_wrong(fields, message):
    with pytest.raises(ValueError) as error:
        LinkProfile(name="x", **{"rate_bit_s": 1e6, **fields})
    assert str(error.value) == message


@pytest.mark.parametrize(("text", "message"), [
    ("", "empty link profile or empty item in ''"),
    ("rate=1mbit,", "empty link profile or empty item in 'rate=1mbit,'"),
    ("wifi-5g", "unknown link profile 'wifi-5g'; known: ideal, wifi-a2g-300m, wifi-a2a, or key=value items"),
    ("rate=1mbit,speed=3", "bad link item 'speed=3' in 'rate=1mbit,speed=3': expected key=value with key one of "
                           "rate, latency, jitter, loss, drop, shared, fragment"),
    ("rate=1mbit,latency", "bad link item 'latency' in 'rate=1mbit,latency': expected key=value with key one of "
                           "rate, latency, jitter, loss, drop, shared, fragment"),
    ("rate=1mbit,rate=2mbit", "link item 'rate' given twice in 'rate=1mbit,rate=2mbit'"),
    ("latency=2ms", "custom link 'latency=2ms' needs a rate, e.g. rate=24mbit"),
    ("rate=1mbit,shared=maybe", "bad shared 'maybe': expected one of yes, no, swarm"),
    ("rate=24", "bad rate '24': expected a number with one of the units bit, kbit, mbit, gbit"),
    ("rate=1mbit,latency=2", "bad latency '2': expected a number with one of the units us, ms, s"),
    ("rate=1mbit,jitter=x", "bad jitter 'x': expected a number with one of the units us, ms, s"),
    ("rate=1mbit,loss=lots", "bad loss 'lots': expected a fraction such as 0.01 or a percentage such as 1%"),
    ("rate=1mbit,fragment=1.5", "bad fragment '1.5': expected a whole number of bytes"),
])
def test_parse_errors_exactly(text, message):
    with pytest.raises(ValueError) as error:
        parse_link_profile(text)
    assert str(error.value) == message


def test_schedule_errors_exactly():
    links = LinkModel(LinkProfile(name="x", rate_bit_s=1e6))
    with pytest.raises(ValueError) as error:
        links.schedule("a", "a", 1, 0.0)
    assert str(error.value) == "a link needs two different nodes, got 'a' -> 'a'"
    with pytest.raises(ValueError) as error:
        links.schedule("a", "b", -1, 0.0)
    assert str(error.value) == "message size must be >= 0 bytes, got -1"
    assert links.schedule("a", "b", 0, 0.0).nbytes == 0


def test_the_named_profiles_cite_their_sources():
    assert LINK_PROFILES["ideal"].source == (
        "no link: delivery at the send time (the paper's latencies count no communication)")
    assert LINK_PROFILES["wifi-a2g-300m"].source == (
        "Yanmaz et al., IEEE INFOCOM 2013: about 12 Mbit/s air-to-ground at about 300 m, 5 GHz 802.11n")
    assert LINK_PROFILES["wifi-a2a"].source == (
        "assumed: twice the 300 m air-to-ground throughput of Yanmaz et al. (INFOCOM 2013) "
        "for UAVs in one formation; airborne 802.11n far below nominal (Asadpour et al., WiNTECH 2013)")


def test_the_default_seed_is_zero():
    profile = LinkProfile(name="x", rate_bit_s=8e6, latency_ms=4.0, jitter_ms=2.0, loss=0.2, sharing=Sharing.LINK)
    assert LinkModel(profile).seed == 0
    assert LinkModel(profile).schedule("a", "b", 9_000, 0.0) == LinkModel(profile, seed=0).schedule("a", "b", 9_000, 0.0)


@pytest.mark.parametrize("jitter_ms", [1.0, 2.0])
def test_without_loss_the_stream_gives_only_jitter(jitter_ms):
    import zlib

    profile = LinkProfile(name="x", rate_bit_s=8e6, latency_ms=4.0, jitter_ms=jitter_ms, sharing=Sharing.LINK)
    rng = np.random.default_rng([3, zlib.crc32(b"a"), zlib.crc32(b"b")])
    links = LinkModel(profile, seed=3)
    for send_ms in (0.0, 100.0):
        transfer = links.schedule("a", "b", 8_000, send_ms)
        assert transfer.retransmitted_fragments == 0
        assert transfer.delivery_ms == pytest.approx(send_ms + 8.0 + 4.0 + float(rng.uniform(-jitter_ms, jitter_ms)))


def test_without_jitter_the_stream_gives_only_retransmissions():
    import zlib

    profile = LinkProfile(name="x", rate_bit_s=8e6, latency_ms=4.0, loss=0.4, fragment_bytes=1000, sharing=Sharing.LINK)
    rng = np.random.default_rng([5, zlib.crc32(b"a"), zlib.crc32(b"b")])
    links = LinkModel(profile, seed=5)
    for send_ms in (0.0, 1000.0):
        expected = int(rng.negative_binomial(3, 0.6))
        transfer = links.schedule("a", "b", 3_000, send_ms)
        assert transfer.retransmitted_fragments == expected
        assert transfer.delivery_ms == pytest.approx(transfer.end_ms + 4.0)


def test_an_instant_message_does_not_hold_the_channel_for_an_earlier_send():
    links = LinkModel(LinkProfile(name="x", rate_bit_s=math.inf, sharing=Sharing.SWARM))
    assert links.schedule("a", "b", 1_000, 10.0).start_ms == 10.0
    assert links.schedule("c", "d", 1_000, 1.0).start_ms == 1.0


def test_the_order_of_deliveries_is_kept_per_link_only():
    links = LinkModel(LinkProfile(name="x", rate_bit_s=8e6, latency_ms=1.0, sharing=Sharing.LINK))
    slow = links.schedule("a", "b", 1_000_000, 0.0)
    fast = links.schedule("c", "d", 1_000, 0.0)
    assert slow.delivery_ms == 1001.0 and fast.delivery_ms == 2.0


def test_transfers_are_frozen():
    import dataclasses

    transfer = LinkModel(LinkProfile(name="x", rate_bit_s=8e6)).schedule("a", "b", 10, 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        transfer.delivery_ms = 0.0  # type: ignore[misc]
