"""The real-time shaper: messages are delivered in wall time when the link model says."""

from __future__ import annotations

import threading
import time

import pytest

from skyseg_edge.emulation.link import LinkModel, LinkProfile, Sharing
from skyseg_edge.emulation.shaper import RealTimeShaper

#: 10,000 B at 8 Mbit/s take 10 ms; the latency adds 20 ms.
RATE_BIT_S = 8e6
MESSAGE_BYTES = 10_000
LATENCY_MS = 20.0
#: Scheduling slack of a loaded shared machine.
TOLERANCE_S = 0.025


def shaper_for(sharing: Sharing = Sharing.SWARM) -> RealTimeShaper:
    return RealTimeShaper(LinkModel(LinkProfile("test", rate_bit_s=RATE_BIT_S, latency_ms=LATENCY_MS, sharing=sharing)))


class Arrivals:
    def __init__(self) -> None:
        self.started_s = time.monotonic()
        self.times_s: dict[str, float] = {}
        self.lock = threading.Lock()

    def callback(self, name: str):
        def deliver() -> None:
            with self.lock:
                self.times_s[name] = time.monotonic() - self.started_s

        return deliver


def test_messages_arrive_after_their_modelled_transit():
    arrivals = Arrivals()
    with shaper_for() as shaper:
        transfers = [
            shaper.submit(f"f{i}", "leader", MESSAGE_BYTES, 0.0, arrivals.callback(f"f{i}")) for i in (1, 2, 3)
        ]
    assert [t.delivery_ms for t in transfers] == pytest.approx([30.0, 40.0, 50.0])
    for i, transfer in zip((1, 2, 3), transfers):
        assert transfer.delivery_ms / 1000 <= arrivals.times_s[f"f{i}"] + 0.002
        assert arrivals.times_s[f"f{i}"] < transfer.delivery_ms / 1000 + TOLERANCE_S
    assert list(arrivals.times_s) == ["f1", "f2", "f3"]


def test_the_delay_counts_from_the_wall_send_time():
    arrivals = Arrivals()
    with shaper_for() as shaper:
        shaper.submit("f1", "leader", MESSAGE_BYTES, 0.0, arrivals.callback("late"), sent_wall_s=time.time() - 0.030)
    assert arrivals.times_s["late"] < TOLERANCE_S


def test_a_link_delivers_in_submission_order():
    order: list[int] = []
    shaper = RealTimeShaper(LinkModel(LinkProfile("test", rate_bit_s=1e9, sharing=Sharing.LINK)))
    shaper.submit("a", "b", 100, 0.0, lambda: order.append(1), sent_wall_s=time.time())
    shaper.submit("a", "b", 100, 0.0, lambda: order.append(2), sent_wall_s=time.time() - 1.0)
    shaper.close()
    assert order == [1, 2]


def test_a_failing_callback_does_not_stop_later_deliveries():
    delivered = threading.Event()

    def fail() -> None:
        raise RuntimeError("broken consumer")

    with shaper_for() as shaper:
        shaper.submit("a", "b", MESSAGE_BYTES, 0.0, fail)
        shaper.submit("a", "b", MESSAGE_BYTES, 0.0, delivered.set)
    assert delivered.is_set()


def test_close_without_drain_drops_pending_messages():
    delivered: list[str] = []
    shaper = RealTimeShaper(LinkModel(LinkProfile("slow", rate_bit_s=8e3, sharing=Sharing.LINK)))
    shaper.submit("a", "b", 10_000, 0.0, lambda: delivered.append("x"))  # 10 s
    assert shaper.pending == 1
    assert shaper.close(drain=False) == 1
    assert delivered == []
    with pytest.raises(RuntimeError, match="closed"):
        shaper.submit("a", "b", 1, 0.0, lambda: None)
