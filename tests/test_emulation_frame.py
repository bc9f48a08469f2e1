"""A frame's device-clock latency: the paper's L-3F figure and the cost of a shared channel."""

from __future__ import annotations

import pytest

from skyseg_edge.emulation.clock import DeviceClock, FrameTimes, transit_time
from skyseg_edge.emulation.device import get_device_profile
from skyseg_edge.emulation.frame import (
    FollowerPath,
    critical_path_ms,
    predict_frame,
)
from skyseg_edge.emulation.link import LinkModel, parse_link_profile
from skyseg_edge.protocol import PAPER_BNSTATS_BYTES, PAPER_RESULT_BYTES

FOLLOWERS = ("follower-1", "follower-2", "follower-3")
SDD_HW = (400, 600)
PAPER_LEADER_MS = 374.333
PAPER_FOLLOWER_MS = 172.614
#: A PatchRequest is a small header-only message.
REQUEST_BYTES = 300
SELECTION_MS = 4.0
FUSION_MS = 18.0


def test_critical_path_takes_the_slowest_follower():
    fast = FollowerPath(request_transit_ms=1.0, capture_ms=0.0, inference_ms=172.6, result_transit_ms=480.0)
    slow = FollowerPath(request_transit_ms=1.0, capture_ms=0.0, inference_ms=172.6, result_transit_ms=1440.0)
    assert critical_path_ms(374.3, 4.0, [fast, slow], 18.0) == pytest.approx(374.3 + 4.0 + 1.0 + 172.6 + 1440.0 + 18.0)
    assert critical_path_ms(374.3, 4.0, [], 18.0) == pytest.approx(396.3)


def test_l3f_frame_on_ideal_links_is_the_papers_latency_plus_fusion():
    prediction = predict_frame(
        get_device_profile("tx2-maxn"),
        LinkModel(parse_link_profile("ideal")),
        FOLLOWERS,
        request_bytes=REQUEST_BYTES,
        selection_ms=SELECTION_MS,
        fusion_ms=FUSION_MS,
    )
    paper_ms = PAPER_LEADER_MS + PAPER_FOLLOWER_MS + FUSION_MS
    assert prediction.latency_ms == pytest.approx(paper_ms, rel=0.05)
    assert prediction.latency_ms == pytest.approx(paper_ms + SELECTION_MS)


def _l3f_latency_ms(link: str, bnstats_bytes_per_peer: int) -> float:
    return predict_frame(
        get_device_profile("tx2-maxn"),
        LinkModel(parse_link_profile(link)),
        FOLLOWERS,
        request_bytes=0,
        bnstats_bytes_per_peer=bnstats_bytes_per_peer,
        selection_ms=SELECTION_MS,
        fusion_ms=FUSION_MS,
    ).latency_ms


def test_shared_24_mbit_channel_adds_the_transfer_of_three_results():
    ideal_ms = _l3f_latency_ms("ideal", bnstats_bytes_per_peer=0)
    shared_ms = _l3f_latency_ms("rate=24mbit,latency=2ms,shared=yes", bnstats_bytes_per_peer=0)
    three_results_ms = 3 * PAPER_RESULT_BYTES * 8 / 24e6 * 1000  # 1440 ms
    # + the request's and the last result's 2 ms latency
    assert shared_ms - ideal_ms == pytest.approx(three_results_ms + 2 * 2.0)


def test_bn_stats_sent_after_a_result_delay_the_next_followers_result():
    """Hand-computed at 24 Mbit/s: each follower sends its result, then 2 x 71,488 B of BN stats.

    Half-duplex radios: follower 1's result [0, 480], its BN stats [480, 527.66] (to 2, then 3);
    follower 2's radio is busy receiving until 503.83, so its result is [503.83, 983.83], its BN
    stats [983.83, 1031.49]; follower 3's result [1031.49, 1511.49] (times after the sends).
    """
    bnstats_ms = PAPER_BNSTATS_BYTES * 8 / 24e6 * 1000
    with_bnstats_ms = _l3f_latency_ms("rate=24mbit,shared=yes", PAPER_BNSTATS_BYTES)
    ideal_ms = _l3f_latency_ms("ideal", 0)
    assert with_bnstats_ms - ideal_ms == pytest.approx(3 * 480.0 + 3 * bnstats_ms)
    assert 3 * 480.0 + 3 * bnstats_ms == pytest.approx(1511.49, abs=0.01)


class Process:
    """One UAV process as the runtime runs it: its own device clock and its own link model."""

    def __init__(self, name: str, link: str) -> None:
        self.name = name
        self.clock = DeviceClock(get_device_profile("tx2-maxn"))
        self.links = LinkModel(parse_link_profile(link), seed=11)

    def send(self, dst: str, nbytes: int) -> tuple[str, int, float, float]:
        """Schedule on the own radio; the message carries its send time and when it left the radio."""
        transfer = self.links.schedule(self.name, dst, nbytes, self.clock.now_ms())
        return self.name, nbytes, transfer.send_ms, transfer.start_ms

    def receive(self, message: tuple[str, int, float, float]) -> float:
        src, nbytes, send_ms, radio_start_ms = message
        transfer = self.links.schedule(src, self.name, nbytes, send_ms, not_before_ms=radio_start_ms)
        self.clock.receive(transfer.delivery_ms)
        return transit_time(transfer, wall_ms=0.0).device_ms


@pytest.mark.parametrize("link", ["ideal", "rate=24mbit,latency=2ms,jitter=1ms,shared=yes", "wifi-a2g-300m,loss=0.01"])
def test_per_process_clocks_and_link_models_agree_with_the_frame_prediction(link):
    leader = Process("leader", link)
    followers = {name: Process(name, link) for name in FOLLOWERS}
    frame = FrameTimes()
    leader.clock.compute("segformer-b1", SDD_HW, wall_ms=300.0)
    leader.clock.advance(wall_ms=SELECTION_MS)
    requests = {name: leader.send(name, REQUEST_BYTES) for name in FOLLOWERS}
    results = {}
    for name, follower in followers.items():
        request_transit_ms = follower.receive(requests[name])
        follower.clock.compute("deeplabv3plus-mobilenetv2", SDD_HW, wall_ms=200.0)
        results[name] = (request_transit_ms, follower.send("leader", PAPER_RESULT_BYTES), follower.clock.now_ms())
    paths = []
    for name, (request_transit_ms, message, _) in sorted(results.items(), key=lambda item: item[1][1][3]):
        result_transit_ms = leader.receive(message)
        paths.append(FollowerPath(request_transit_ms, 0.0, PAPER_FOLLOWER_MS, result_transit_ms))
    with leader.clock.stage("fusion", frame, device_ms=FUSION_MS):
        pass

    predicted = predict_frame(
        get_device_profile("tx2-maxn"),
        LinkModel(parse_link_profile(link), seed=11),
        FOLLOWERS,
        request_bytes=REQUEST_BYTES,
        bnstats_bytes_per_peer=0,
        selection_ms=SELECTION_MS,
        fusion_ms=FUSION_MS,
    )
    assert leader.clock.now_ms() == pytest.approx(predicted.latency_ms)
    assert critical_path_ms(PAPER_LEADER_MS, SELECTION_MS, paths, FUSION_MS) == pytest.approx(predicted.latency_ms)
