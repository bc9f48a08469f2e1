"""Messages the emulated link drops whole never reach Zenoh and are counted by their sender."""

from __future__ import annotations

import queue
import time

import numpy as np

from skyseg_edge.emulation import LinkModel, parse_link_profile
from skyseg_edge.emulation.radio import Radio
from skyseg_edge.protocol import RefinementResult
from skyseg_edge.transport import Transport, ZenohSettings, free_loopback_ports, loopback_endpoint
from skyseg_edge.transport import keys

SWARM = "skyseg-drop-test"
TIMEOUT_S = 10.0
MESSAGES = 60
PROFILE = "rate=100mbit,latency=1ms,shared=yes,drop=30%"
SEED = 4


def result(frame_id: int) -> RefinementResult:
    return RefinementResult(frame_id=frame_id, follower_id=2, patch=(0, 0), labels=np.ones((2, 3), np.int16),
                            probabilities=np.full((2, 3), 0.5, np.float32))


def test_dropped_messages_are_not_delivered_and_are_counted_lost_on_link():
    profile = parse_link_profile(PROFILE)
    expected_drops = LinkModel(profile, seed=SEED)  # what any process with this seed draws
    expected = [frame for frame in range(MESSAGES) if not expected_drops.drops("follower-2", "leader")]
    assert 0 < len(expected) < MESSAGES
    leader_port, follower_port = free_loopback_ports(2)
    inbox: queue.Queue = queue.Queue()
    with (
        Transport(ZenohSettings(listen=[loopback_endpoint(leader_port)]), swarm=SWARM, role="leader", node_id=0,
                  radio=Radio("leader", profile, SEED)) as leader,
        Transport(ZenohSettings(listen=[loopback_endpoint(follower_port)], connect=[loopback_endpoint(leader_port)]),
                  swarm=SWARM, role="follower", node_id=2, radio=Radio("follower-2", profile, SEED)) as follower,
    ):
        leader.subscribe_results(inbox)
        assert follower.wait_for_subscribers(keys.result_key(SWARM, 2), TIMEOUT_S)
        sizes = [follower.send_result(result(frame), sent_device_ms=10.0 * frame) for frame in range(MESSAGES)]
        got: list[int] = []
        deadline = time.monotonic() + TIMEOUT_S
        while len(got) < len(expected) and time.monotonic() < deadline:
            try:
                delivery = leader.decode(inbox.get(timeout=0.1))
            except queue.Empty:
                continue
            got.append(delivery.message.frame_id)
        time.sleep(0.5)  # anything more would arrive now
        while not inbox.empty():
            got.append(leader.decode(inbox.get_nowait()).message.frame_id)
        counters = follower.counters.snapshot()
    assert got == expected
    lost = MESSAGES - len(expected)
    assert counters["lost_on_link"]["by_type"]["result"]["messages"] == lost
    assert counters["lost_on_link"]["by_link"] == {"follower-2->leader": counters["lost_on_link"]["by_type"]["result"]}
    assert counters["lost_on_link"]["by_type"]["result"]["data_bytes"] == lost * result(0).data_bytes
    assert counters["sent"]["by_type"]["result"]["messages"] == len(expected)
    assert sum(sizes) == (counters["sent"]["by_type"]["result"]["payload_bytes"]
                          + counters["lost_on_link"]["by_type"]["result"]["payload_bytes"])


def test_without_drop_nothing_is_lost():
    leader_port, follower_port = free_loopback_ports(2)
    profile = parse_link_profile("rate=100mbit,shared=yes")
    inbox: queue.Queue = queue.Queue()
    with (
        Transport(ZenohSettings(listen=[loopback_endpoint(leader_port)]), swarm=SWARM, role="leader", node_id=0,
                  radio=Radio("leader", profile)) as leader,
        Transport(ZenohSettings(listen=[loopback_endpoint(follower_port)], connect=[loopback_endpoint(leader_port)]),
                  swarm=SWARM, role="follower", node_id=2, radio=Radio("follower-2", profile)) as follower,
    ):
        leader.subscribe_results(inbox)
        assert follower.wait_for_subscribers(keys.result_key(SWARM, 2), TIMEOUT_S)
        for frame in range(10):
            follower.send_result(result(frame))
        got = [leader.decode(inbox.get(timeout=TIMEOUT_S)).message.frame_id for _ in range(10)]
        counters = follower.counters.snapshot()
    assert got == list(range(10))
    assert counters["lost_on_link"] == {"by_type": {}, "by_link": {}}
