"""Radio link profiles and the per-message link model (DESIGN section 7).

A `LinkProfile` is data: goodput rate, one-way latency, jitter, per-fragment loss, whole-message
drop and how the channel is shared. `LinkModel` turns one message (source, destination, size, send device time)
into a `Transfer` with its device-clock delivery time:

    start    = max(send, busy-until of every transmitter the message needs)
    airtime  = 8 * (bytes + retransmitted bytes) / rate
    end      = start + airtime            (the transmitters are busy until `end`)
    delivery = max(end + latency + jitter, previous delivery on the same link)

Channel sharing (`Sharing`):
- `link`: every directed link has its own transmitter (point-to-point wires, one `tbf` each);
- `radio`: each node has one half-duplex radio, as on ad-hoc WiFi: a message occupies the
  sender's and the receiver's radio, so all links of one node share one busy-until;
- `swarm`: the whole swarm is one collision domain, one message on the air at a time.

Loss on a reliable link costs time, never data: each fragment (`fragment_bytes`) is resent until
it gets through, so the number of retransmissions of a message of n fragments is negative-binomial
(n, 1 - loss). Retransmissions and jitter come from a seeded random stream per directed link, so a
link's schedule depends only on the seed and the messages on that link, not on other links or on
the process that computes it.

Drop is the unreliable case: the sender decides (`drops`, from a second seeded stream per directed
link) that a message is lost whole. A dropped message still occupies the transmitters for its
airtime (`schedule(..., dropped=True)`), but its retransmissions come from the drop stream and it
has no delivery, so the link's own stream stays the same at both ends: the receiver never sees it.

The model's only state is a busy-until per transmitter, the last delivery per link and the random
stream per link. It is FIFO in the order `schedule` is called: callers schedule messages in the
order they are sent (a message scheduled later is never served earlier, no gap is back-filled).
"""

from __future__ import annotations

import enum
import math
import re
import zlib
from dataclasses import dataclass, replace

import numpy as np

#: A transmitter busy (or a link's last delivery) more than this far past a new message's time
#: is taken as free: no real backlog comes near it (seconds at most), and a message stamped far
#: in the future (a wrong or forged clock) cannot hold a link for the rest of a mission.
MAX_BACKLOG_MS = 60_000.0


def _within_backlog(until_ms: float, now_ms: float) -> float:
    """`until_ms` if it is at most `MAX_BACKLOG_MS` past `now_ms`, else -inf (free)."""
    return until_ms if until_ms - now_ms <= MAX_BACKLOG_MS else -math.inf


#: Fragment size of the loss model: one Ethernet / 802.11 MTU.
DEFAULT_FRAGMENT_BYTES = 1500

_BITS_PER_BYTE = 8
_MS_PER_S = 1000.0


class Sharing(str, enum.Enum):
    """Which transmitters one message occupies (module docstring)."""

    LINK = "link"
    RADIO = "radio"
    SWARM = "swarm"

    def __str__(self) -> str:  # the value, as a link profile writes it
        return self.value


@dataclass(frozen=True)
class LinkProfile:
    """One radio link, the same for every pair of nodes in a swarm.

    rate_bit_s: application goodput in bit/s (`math.inf`: no serialisation time).
    latency_ms: one-way delay added after the last bit is sent.
    jitter_ms: delay varies uniformly in [latency - jitter, latency + jitter]; at most latency.
    loss: probability that one fragment is lost and resent, in [0, 1).
    drop: probability that a whole message is lost on the link (never delivered), in [0, 1].
    sharing: how the channel is shared between links.
    source: where the figures come from.
    """

    name: str
    rate_bit_s: float
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    drop: float = 0.0
    sharing: Sharing = Sharing.RADIO
    fragment_bytes: int = DEFAULT_FRAGMENT_BYTES
    source: str = ""

    def __post_init__(self) -> None:
        if not self.rate_bit_s > 0:
            raise ValueError(f"link {self.name!r}: rate must be positive, got {self.rate_bit_s} bit/s")
        if self.latency_ms < 0:
            raise ValueError(f"link {self.name!r}: latency must be >= 0, got {self.latency_ms} ms")
        if not 0 <= self.jitter_ms <= self.latency_ms:
            raise ValueError(
                f"link {self.name!r}: jitter must be in [0, latency], got jitter {self.jitter_ms} ms "
                f"with latency {self.latency_ms} ms (the delay latency +- jitter must stay >= 0)"
            )
        if not 0 <= self.loss < 1:
            raise ValueError(f"link {self.name!r}: loss must be in [0, 1), got {self.loss}")
        if not 0 <= self.drop <= 1:
            raise ValueError(f"link {self.name!r}: drop must be in [0, 1], got {self.drop}")
        if self.fragment_bytes < 1:
            raise ValueError(f"link {self.name!r}: fragment size must be >= 1 byte, got {self.fragment_bytes}")

    def serialisation_ms(self, nbytes: float) -> float:
        """Time to put `nbytes` on the air at this link's rate, in ms."""
        return _BITS_PER_BYTE * nbytes / self.rate_bit_s * _MS_PER_S


#: Yanmaz, Kuschnig, Bettstetter, "Achieving air-ground communications in 802.11 networks with
#: three-dimensional aerial mobility", IEEE INFOCOM 2013 (mini-conference): quadrotor to ground
#: station, 802.11n at 5 GHz, "a throughput of 12 Mbps can be achieved at distances in the order
#: of 300 m". The figure is a measured throughput, so MAC retransmissions are already in it.
WIFI_A2G_300M_RATE_BIT_S = 12e6

#: No air-to-air measurement is cited for the rate: the followers fly in one formation, well inside
#: the 300 m of the air-to-ground figure, and are assumed to reach twice its throughput. Asadpour et
#: al., "From ground to aerial communication: dissecting WLAN 802.11n for the drones" (ACM WiNTECH
#: 2013) measured that airborne 802.11n throughput stays far below the nominal PHY rates, which is
#: why the assumption stays at tens of Mbit/s rather than 802.11n's nominal hundreds.
WIFI_A2A_RATE_BIT_S = 24e6

#: One-way delay and jitter of one 802.11 hop without contention: an assumption (a few ms of
#: channel access and driver queueing), not a measured figure; contention is modelled separately.
WIFI_HOP_LATENCY_MS = 2.0
WIFI_HOP_JITTER_MS = 1.0

LINK_PROFILES: dict[str, LinkProfile] = {
    profile.name: profile
    for profile in (
        LinkProfile(
            name="ideal",
            rate_bit_s=math.inf,
            sharing=Sharing.LINK,
            source="no link: delivery at the send time (the paper's latencies count no communication)",
        ),
        LinkProfile(
            name="wifi-a2g-300m",
            rate_bit_s=WIFI_A2G_300M_RATE_BIT_S,
            latency_ms=WIFI_HOP_LATENCY_MS,
            jitter_ms=WIFI_HOP_JITTER_MS,
            source="Yanmaz et al., IEEE INFOCOM 2013: about 12 Mbit/s air-to-ground at about 300 m, 5 GHz 802.11n",
        ),
        LinkProfile(
            name="wifi-a2a",
            rate_bit_s=WIFI_A2A_RATE_BIT_S,
            latency_ms=WIFI_HOP_LATENCY_MS,
            jitter_ms=WIFI_HOP_JITTER_MS,
            source=(
                "assumed: twice the 300 m air-to-ground throughput of Yanmaz et al. (INFOCOM 2013) "
                "for UAVs in one formation; airborne 802.11n far below nominal (Asadpour et al., WiNTECH 2013)"
            ),
        ),
    )
}

DEFAULT_LINK = "ideal"

_CUSTOM_KEYS = ("rate", "latency", "jitter", "loss", "drop", "shared", "fragment")
_RATE_UNITS_BIT_S = {"bit": 1.0, "kbit": 1e3, "mbit": 1e6, "gbit": 1e9}
_TIME_UNITS_MS = {"us": 1e-3, "ms": 1.0, "s": 1e3}
_SHARED_VALUES = {"yes": Sharing.RADIO, "no": Sharing.LINK, "swarm": Sharing.SWARM}
_QUANTITY = re.compile(r"^\s*((?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)\s*([a-zA-Z]*)\s*$")


def _parse_quantity(text: str, units: dict[str, float], what: str) -> float:
    match = _QUANTITY.match(text)
    unit = match.group(2).lower() if match else ""
    if not match or unit not in units:
        raise ValueError(f"bad {what} {text!r}: expected a number with one of the units {', '.join(units)}")
    return float(match.group(1)) * units[unit]


def _parse_loss(text: str, what: str = "loss") -> float:
    value = text.strip()
    try:
        return float(value[:-1]) / 100 if value.endswith("%") else float(value)
    except ValueError:
        raise ValueError(f"bad {what} {text!r}: expected a fraction such as 0.01 or a percentage such as 1%") from None


def parse_link_profile(text: str) -> LinkProfile:
    """A link profile from its name (`LINK_PROFILES`) or a custom string.

    Custom: comma-separated `key=value`, optionally after a profile name whose values they replace,
    e.g. `rate=24mbit,latency=2ms,jitter=1ms,loss=0.01,shared=yes` or `wifi-a2a,loss=1%`.
    Keys: rate (bit, kbit, mbit, gbit per second; required without a base profile), latency and
    jitter (us, ms, s), loss (fraction or percent, per fragment, resent), drop (fraction or percent,
    per message, lost whole), shared (yes: half-duplex radio per node, the
    default; no: independent links; swarm: one channel for the swarm), fragment (bytes).
    """
    parts = [part.strip() for part in text.split(",")]
    if not text.strip() or any(not part for part in parts):
        raise ValueError(f"empty link profile or empty item in {text!r}")
    base: LinkProfile | None = None
    if "=" not in parts[0]:
        name = parts.pop(0)
        if name not in LINK_PROFILES:
            raise ValueError(f"unknown link profile {name!r}; known: {', '.join(LINK_PROFILES)}, or key=value items")
        base = LINK_PROFILES[name]
        if not parts:
            return base
    values: dict[str, str] = {}
    for part in parts:
        key, sep, value = (piece.strip() for piece in part.partition("="))
        if not sep or key not in _CUSTOM_KEYS:
            raise ValueError(
                f"bad link item {part!r} in {text!r}: expected key=value with key one of {', '.join(_CUSTOM_KEYS)}"
            )
        if key in values:
            raise ValueError(f"link item {key!r} given twice in {text!r}")
        values[key] = value
    if base is None and "rate" not in values:
        raise ValueError(f"custom link {text!r} needs a rate, e.g. rate=24mbit")
    if "shared" in values and values["shared"].lower() not in _SHARED_VALUES:
        raise ValueError(f"bad shared {values['shared']!r}: expected one of {', '.join(_SHARED_VALUES)}")
    fields: dict[str, object] = {"name": text.strip(), "source": "custom"}
    if "rate" in values:
        fields["rate_bit_s"] = _parse_quantity(values["rate"], _RATE_UNITS_BIT_S, "rate")
    if "latency" in values:
        fields["latency_ms"] = _parse_quantity(values["latency"], _TIME_UNITS_MS, "latency")
    if "jitter" in values:
        fields["jitter_ms"] = _parse_quantity(values["jitter"], _TIME_UNITS_MS, "jitter")
    if "loss" in values:
        fields["loss"] = _parse_loss(values["loss"])
    if "drop" in values:
        fields["drop"] = _parse_loss(values["drop"], "drop")
    if "shared" in values:
        fields["sharing"] = _SHARED_VALUES[values["shared"].lower()]
    if "fragment" in values:
        if not values["fragment"].isdigit():
            raise ValueError(f"bad fragment {values['fragment']!r}: expected a whole number of bytes")
        fields["fragment_bytes"] = int(values["fragment"])
    if base is None:
        return LinkProfile(**fields)  # type: ignore[arg-type]
    fields["source"] = f"{base.source}; changed: {', '.join(values)}"
    return replace(base, **fields)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Transfer:
    """One message through the link model; all times in ms on the device clock."""

    src: str
    dst: str
    nbytes: int
    send_ms: float
    start_ms: float
    airtime_ms: float
    end_ms: float
    delivery_ms: float
    retransmitted_fragments: int
    #: Lost whole on the link: it took its airtime but is never delivered (`delivery_ms` is inf).
    dropped: bool = False

    @property
    def queueing_ms(self) -> float:
        """Wait for busy transmitters before the first bit went out."""
        return self.start_ms - self.send_ms

    @property
    def transit_ms(self) -> float:
        """From send to delivery: queueing, airtime, latency and jitter."""
        return self.delivery_ms - self.send_ms


def link_name(sender: str, receiver: str) -> str:
    """The name of the directed link from node `sender` to node `receiver`: `follower-1->leader`."""
    return f"{sender}->{receiver}"


#: Tells a link's drop stream from its jitter and loss stream.
_DROP_STREAM = 1


def _stable_id(name: str) -> int:
    """A process-independent integer for a node name (Python's str hash is salted per process)."""
    return zlib.crc32(name.encode("utf-8"))


class LinkModel:
    """Schedules messages on the links of one swarm (module docstring for the model).

    In one process that sees every message, the schedule is exact. In the distributed runtime,
    each process keeps its own `LinkModel` with the same profile and seed and schedules every
    message it sends and every message it receives (docs/emulation.md):

        sent = links.schedule(me, dst, nbytes, clock.now_ms())          # sender: its own radio
        # the message carries sent.send_ms and sent.start_ms
        got = links.schedule(src, me, nbytes, send_ms, not_before_ms=start_ms)   # receiver
        clock.receive(got.delivery_ms)
    """

    def __init__(self, profile: LinkProfile, seed: int = 0) -> None:
        self.profile = profile
        self.seed = seed
        self._busy_until_ms: dict[tuple[str, ...], float] = {}
        self._last_delivery_ms: dict[tuple[str, str], float] = {}
        self._rngs: dict[tuple[str, str], np.random.Generator] = {}
        self._drop_rngs: dict[tuple[str, str], np.random.Generator] = {}

    def _transmitters(self, src: str, dst: str) -> tuple[tuple[str, ...], ...]:
        if self.profile.sharing is Sharing.LINK:
            return (("link", src, dst),)
        if self.profile.sharing is Sharing.RADIO:
            return (("radio", src), ("radio", dst))
        return (("swarm",),)

    def _rng(self, src: str, dst: str) -> np.random.Generator:
        key = (src, dst)
        if key not in self._rngs:
            self._rngs[key] = np.random.default_rng([self.seed, _stable_id(src), _stable_id(dst)])
        return self._rngs[key]

    def drops(self, src: str, dst: str) -> bool:
        """Whether the next message the sender puts on `src -> dst` is lost whole: one draw from
        that link's drop stream (seeded like the link's own, separate from it), none at drop 0."""
        if self.profile.drop == 0:
            return False
        return bool(self._drop_rng(src, dst).random() < self.profile.drop)

    def _drop_rng(self, src: str, dst: str) -> np.random.Generator:
        key = (src, dst)
        if key not in self._drop_rngs:
            self._drop_rngs[key] = np.random.default_rng([self.seed, _stable_id(src), _stable_id(dst), _DROP_STREAM])
        return self._drop_rngs[key]

    def _retransmitted_fragments(self, rng: np.random.Generator, fragments: int) -> int:
        if self.profile.loss == 0 or fragments == 0:
            return 0
        return int(rng.negative_binomial(fragments, 1.0 - self.profile.loss))

    def _delay_ms(self, rng: np.random.Generator) -> float:
        profile = self.profile
        if profile.jitter_ms == 0:
            return profile.latency_ms
        return profile.latency_ms + float(rng.uniform(-profile.jitter_ms, profile.jitter_ms))

    def schedule(
        self,
        src: str,
        dst: str,
        nbytes: int,
        send_ms: float,
        not_before_ms: float | None = None,
        *,
        dropped: bool = False,
    ) -> Transfer:
        """Schedule one message of `nbytes` sent at device time `send_ms`; return its `Transfer`.

        `not_before_ms`: the message cannot start earlier, e.g. because the sending process's own
        model found its radio busy until then (that process's `Transfer.start_ms`).
        `dropped`: the sender drew that the message is lost whole (`drops`): it keeps the
        transmitters busy for its airtime, draws its retransmissions from the drop stream, and
        is never delivered (the link's last delivery and its own stream are left as they were).
        """
        if src == dst:
            raise ValueError(f"a link needs two different nodes, got {src!r} -> {dst!r}")
        if nbytes < 0:
            raise ValueError(f"message size must be >= 0 bytes, got {nbytes}")
        profile = self.profile
        rng = self._drop_rng(src, dst) if dropped else self._rng(src, dst)
        fragments = math.ceil(nbytes / profile.fragment_bytes)
        retransmitted = self._retransmitted_fragments(rng, fragments)
        resent_bytes = retransmitted * nbytes / fragments if fragments else 0.0
        airtime_ms = profile.serialisation_ms(nbytes + resent_bytes)
        transmitters = self._transmitters(src, dst)
        earliest_ms = send_ms if not_before_ms is None else max(send_ms, not_before_ms)
        start_ms = max([earliest_ms] + [_within_backlog(self._busy_until_ms.get(key, -math.inf), earliest_ms)
                                        for key in transmitters])
        end_ms = start_ms + airtime_ms
        if airtime_ms > 0:
            for key in transmitters:
                self._busy_until_ms[key] = end_ms
        link = (src, dst)
        if dropped:
            delivery_ms = math.inf
        else:
            delivery_ms = max(end_ms + self._delay_ms(rng),
                              _within_backlog(self._last_delivery_ms.get(link, -math.inf), end_ms))
            self._last_delivery_ms[link] = delivery_ms
        return Transfer(
            src=src,
            dst=dst,
            nbytes=nbytes,
            send_ms=send_ms,
            start_ms=start_ms,
            airtime_ms=airtime_ms,
            end_ms=end_ms,
            delivery_ms=delivery_ms,
            retransmitted_fragments=retransmitted,
            dropped=dropped,
        )
