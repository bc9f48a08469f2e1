"""Air time: how busy each of one node's radio channels was over a window of device time.

The busy fraction of a channel over the window [start_ms, end_ms] of device time is

    busy_fraction = busy_ms / (end_ms - start_ms)
    busy_ms       = length of the union of the channel's transmissions [start, end] (the link
                    model's `Transfer.start_ms` .. `Transfer.end_ms`, retransmissions included),
                    each clipped to the window

so a message on the air across a window's edge counts in each window only for its part inside
it, overlapping transmissions count once, and the fraction is in [0, 1]. The denominator is the
window's elapsed device time, not the air time of its messages or the frame's stages.

The channels of a node (`AirtimeLog.record`, called by `Radio` for every message it schedules):

- each directed link the node takes part in, by its link name (`follower-1->leader`);
- under sharing `radio` (one half-duplex radio per node, the default, e.g. `--link wifi-a2a`)
  the node's own radio, `radio <node>`: busy whenever the node sends or receives;
- under sharing `swarm` the swarm's one channel, `swarm channel`, as this node's model sees it:
  the messages it sends and receives, not those between two other nodes;
- under sharing `link` each link is its own channel: the links only.

A node knows a transmission once it schedules it: a message it receives is scheduled when it
arrives, so a window closed before then does not count it (a result that arrives after the
frame record was written is in no window's figure). Intervals that end before the start of the
last window asked for are forgotten, and at most `MAX_INTERVALS_PER_CHANNEL` are kept.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterable

#: The channel name of a node's own half-duplex radio (sharing `radio`).
RADIO_CHANNEL = "radio {node}"
#: The channel name of the swarm's one collision domain (sharing `swarm`).
SWARM_CHANNEL = "swarm channel"
#: Transmissions kept per channel: a frame puts a few messages on each of a node's channels, so
#: this spans hundreds of frames, and a node that never asks for a window (a follower) stays bounded.
MAX_INTERVALS_PER_CHANNEL = 4096


def busy_ms(intervals: Iterable[tuple[float, float]], start_ms: float, end_ms: float) -> float:
    """Length of the union of `intervals` ((start_ms, end_ms) pairs) inside [start_ms, end_ms]."""
    clipped = sorted((max(a, start_ms), min(b, end_ms)) for a, b in intervals if b > start_ms and a < end_ms)
    total_ms, covered_until_ms = 0.0, start_ms
    for a, b in clipped:
        a = max(a, covered_until_ms)
        if b > a:
            total_ms += b - a
            covered_until_ms = b
    return total_ms


def busy_fraction(intervals: Iterable[tuple[float, float]], start_ms: float, end_ms: float) -> float:
    """`busy_ms` over the window's elapsed device time (module docstring); 0 for an empty window."""
    window_ms = end_ms - start_ms
    return busy_ms(intervals, start_ms, end_ms) / window_ms if window_ms > 0 else 0.0


class AirtimeLog:
    """The transmissions of one node's channels (thread-safe: a node's radio schedules from
    its frame's thread and its receivers')."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._intervals: dict[str, deque[tuple[float, float]]] = {}

    def record(self, channels: Iterable[str], start_ms: float, end_ms: float) -> None:
        """One transmission on the air from `start_ms` to `end_ms`, occupying `channels`."""
        if end_ms <= start_ms:
            return
        with self._lock:
            for channel in channels:
                spans = self._intervals.get(channel)
                if spans is None:
                    spans = self._intervals[channel] = deque(maxlen=MAX_INTERVALS_PER_CHANNEL)
                spans.append((start_ms, end_ms))

    def window(self, start_ms: float, end_ms: float) -> list[dict]:
        """Per channel (sorted by name): `channel`, `busy_ms` and `busy_fraction` over
        [start_ms, end_ms]; then forgets what ended before `start_ms`."""
        with self._lock:
            channels = {name: list(spans) for name, spans in self._intervals.items()}
            for name, spans in self._intervals.items():
                self._intervals[name] = deque((span for span in spans if span[1] > start_ms),
                                              maxlen=MAX_INTERVALS_PER_CHANNEL)
        return [{"channel": name, "busy_ms": busy_ms(spans, start_ms, end_ms),
                 "busy_fraction": busy_fraction(spans, start_ms, end_ms)}
                for name, spans in sorted(channels.items())]
