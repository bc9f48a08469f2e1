"""Transport behaviour with several sessions in this one process, on loopback."""

from __future__ import annotations

import queue
import threading
import time

import numpy as np
import pytest
import zenoh

from skyseg_edge.protocol import BnStats, DecodeError, PatchRequest, RefinementResult, encode
from skyseg_edge.transport import (
    LivelinessEvent,
    Received,
    Transport,
    ZenohSettings,
    free_loopback_ports,
    loopback_endpoint,
)
from skyseg_edge.transport import keys

SWARM = "skyseg-session-test"
TIMEOUT_S = 10.0


def settings(listen: int, *connect: int) -> ZenohSettings:
    return ZenohSettings(listen=[loopback_endpoint(listen)], connect=[loopback_endpoint(p) for p in connect])


def small_result(follower_id: int, frame_id: int = 0) -> RefinementResult:
    return RefinementResult(
        frame_id=frame_id,
        follower_id=follower_id,
        patch=(0, 0),
        labels=np.ones((2, 3), np.int16),
        probabilities=np.full((2, 3), 0.5, np.float32),
    )


def wait_until(condition, timeout_s: float = TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.01)


@pytest.fixture
def leader_and_follower():
    """A leader subscribed to results and a follower subscribed to its patches, connected."""
    leader_port, follower_port = free_loopback_ports(2)
    with (
        Transport(settings(leader_port), swarm=SWARM, role="leader", node_id=0) as leader,
        Transport(settings(follower_port, leader_port), swarm=SWARM, role="follower", node_id=2) as follower,
    ):
        yield leader, follower, leader_port


def test_patch_request_and_result_cross_with_counters(leader_and_follower):
    leader, follower, _ = leader_and_follower
    leader_inbox, follower_inbox = queue.Queue(), queue.Queue()
    leader.subscribe_results(leader_inbox)
    follower.subscribe_patch_requests(follower_inbox)
    assert leader.wait_for_subscribers(keys.patch_key(SWARM, 2), TIMEOUT_S)
    request = PatchRequest(
        frame_id=5, follower_id=2, scene_index=3, patch=(0, 1), grid=(2, 2), box=(600, 0, 1200, 400),
        box_gps=((45.0, 7.0),) * 4, capture_hw=(400, 600), deadline_device_ms=500.0,
    )  # fmt: skip
    sent_bytes = leader.send_patch_request(request, sent_device_ms=100.0)
    envelope = follower.decode(follower_inbox.get(timeout=TIMEOUT_S)).envelope
    assert envelope.message == request and envelope.sender == "leader" and envelope.sent_device_ms == 100.0
    assert envelope.payload_bytes == sent_bytes
    assert follower.wait_for_subscribers(keys.result_key(SWARM, 2), TIMEOUT_S)
    follower.send_result(small_result(2, frame_id=5))
    assert leader.decode(leader_inbox.get(timeout=TIMEOUT_S)).message.frame_id == 5
    sent = leader.counters.snapshot()["sent"]
    assert sent["by_link"] == {"leader->follower-2": {"messages": 1, "data_bytes": 0, "payload_bytes": sent_bytes}}
    assert set(leader.counters.snapshot()["received"]["by_link"]) == {"follower-2->leader"}


def test_liveliness_history_and_replay_report_followers_already_alive():
    follower_port, leader_port = free_loopback_ports(2)
    with Transport(settings(follower_port), swarm=SWARM, role="follower", node_id=7) as follower:
        follower.announce()
        follower.announce()  # idempotent
        with Transport(settings(leader_port, follower_port), swarm=SWARM, role="leader", node_id=0) as leader:
            wait_until(lambda: leader.alive_followers() == {7})
            inbox = queue.Queue()
            leader.subscribe_liveliness(inbox)
            event = inbox.get(timeout=TIMEOUT_S)
            assert isinstance(event, LivelinessEvent) and (event.node_id, event.joined) == (7, True)
            assert follower.alive_followers() == set()  # the leader is no follower, itself excluded


def test_malformed_payloads_are_counted_and_dropped(leader_and_follower):
    leader, _, leader_port = leader_and_follower
    inbox = queue.Queue()
    leader.subscribe_results(inbox)
    (port,) = free_loopback_ports(1)
    session = zenoh.open(settings(port, leader_port).to_zenoh_config())  # an outsider's raw session
    try:
        junk = session.declare_publisher(keys.result_key(SWARM, 3))
        wrong_key = session.declare_publisher(f"{SWARM}/result/not-an-id")
        wait_until(lambda: junk.matching_status.matching and wrong_key.matching_status.matching)
        junk.put(b"\x00 not a message")
        junk.put(encode(small_result(4), swarm=SWARM, sender="follower-4"))  # follower 4 on 3's key
        junk.put(encode(small_result(3), swarm="other-swarm", sender="follower-3"))
        wrong_key.put(encode(small_result(3), swarm=SWARM, sender="follower-3"))
        junk.put(encode(small_result(3), swarm=SWARM, sender="leader"))  # a sender the key does not name
        junk.put(encode(small_result(3), swarm=SWARM, sender="follower-3", sent_device_ms=1e308))
        for _ in range(4):
            assert leader.decode(inbox.get(timeout=TIMEOUT_S)) is None
        last = inbox.get(timeout=TIMEOUT_S)
        assert leader.decode(last, sent_before_device_ms=60_000.0) is None, "stamped beyond any real sender"
        wait_until(lambda: leader.counters.snapshot()["malformed"].get("result") == 6)
    finally:
        session.close()
    assert inbox.empty()
    assert leader.counters.snapshot()["received"]["by_type"] == {}
    rejected = leader.counters.snapshot()["rejected"]["result"]
    assert rejected == {"key": 1, "sender": 2, "sent_device_ms": 1, "wire": 2}


def test_a_full_inbox_drops_and_counts_instead_of_blocking(leader_and_follower):
    leader, follower, _ = leader_and_follower
    inbox = queue.Queue(maxsize=1)
    leader.subscribe_results(inbox)
    assert follower.wait_for_subscribers(keys.result_key(SWARM, 2), TIMEOUT_S)
    for frame_id in range(3):
        follower.send_result(small_result(2, frame_id))
    wait_until(lambda: leader.counters.snapshot()["dropped"].get("result") == 2)
    assert isinstance(inbox.get_nowait(), Received)


def test_bnstats_go_to_the_addressed_follower_only():
    ports = free_loopback_ports(3)
    with (
        Transport(settings(ports[0]), swarm=SWARM, role="follower", node_id=1) as one,
        Transport(settings(ports[1], ports[0]), swarm=SWARM, role="follower", node_id=2) as two,
        Transport(settings(ports[2], ports[0], ports[1]), swarm=SWARM, role="follower", node_id=3) as three,
    ):
        inbox_one, inbox_two = queue.Queue(), queue.Queue()
        one.subscribe_bnstats(inbox_one)
        two.subscribe_bnstats(inbox_two)
        stats = BnStats(
            frame_id=1, sender_id=3, layout_fingerprint="fp",
            means=np.zeros(8, np.float16), variances=np.ones(8, np.float16),
        )  # fmt: skip
        assert three.wait_for_subscribers(keys.bnstats_key(SWARM, 2, 3), TIMEOUT_S)
        three.send_bnstats(2, stats)
        envelope = two.decode(inbox_two.get(timeout=TIMEOUT_S), bn_fingerprint="fp", bn_channels=8).envelope
        assert envelope.message.sender_id == 3 and envelope.data_bytes == 32
        assert set(three.counters.snapshot()["sent"]["by_link"]) == {"follower-3->follower-2"}
    assert inbox_one.empty()


def test_sends_on_a_closed_transport_fail_clearly():
    (port,) = free_loopback_ports(1)
    transport = Transport(settings(port), swarm=SWARM, role="follower", node_id=1)
    transport.close()
    transport.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        transport.send_result(small_result(1))


def test_in_real_time_a_message_is_held_until_its_modelled_delivery_and_never_much_longer():
    from types import SimpleNamespace

    from skyseg_edge.transport.session import MAX_HOLD_MS

    now_ns = time.time_ns()
    sent = SimpleNamespace(sent_wall_ns=now_ns, sent_device_ms=100.0)
    started = time.monotonic()
    in_hand_ns = Transport._hold(sent, delivery_ms=150.0, received_wall_ns=now_ns)
    assert in_hand_ns == now_ns + 50_000_000, "the 50 ms transit after the sender's stamp"
    assert time.monotonic() - started >= 0.045
    # A stamp far in the future (a wrong clock, a forged header) is held MAX_HOLD_MS past arrival at most.
    forged = SimpleNamespace(sent_wall_ns=now_ns + 3_600 * 10**9, sent_device_ms=0.0)
    arrived_ns = time.time_ns() - round(MAX_HOLD_MS * 1e6) + 20_000_000
    started = time.monotonic()
    assert Transport._hold(forged, delivery_ms=5.0, received_wall_ns=arrived_ns) == arrived_ns + round(MAX_HOLD_MS * 1e6)
    assert time.monotonic() - started < 1.0


def test_a_followers_report_reaches_the_leader_when_it_answers_and_a_bad_one_is_counted():
    """The end-of-mission report query: the follower answers from its own thread when it is
    ready; a report that `admit` refuses, or one that is not JSON, is counted and left out."""
    leader_port, first_port, second_port = free_loopback_ports(3)
    queries_1, queries_2 = queue.Queue(), queue.Queue()
    with (
        Transport(settings(leader_port), swarm=SWARM, role="leader", node_id=0, followers=2) as leader,
        Transport(settings(first_port, leader_port), swarm=SWARM, role="follower", node_id=1) as first,
        Transport(settings(second_port, leader_port), swarm=SWARM, role="follower", node_id=2) as second,
    ):
        first.serve_report(queries_1)
        second.serve_report(queries_2)
        time.sleep(0.5)  # the queryables' declarations reach the leader

        def answer_later(transport, queries, report):
            query = queries.get(timeout=TIMEOUT_S)
            time.sleep(0.3)  # the node finishes its frame first
            transport.answer_report(query, report)

        good = {"node": "follower-1", "frames": 3}
        threads = [threading.Thread(target=answer_later, args=(first, queries_1, good)),
                   threading.Thread(target=answer_later, args=(second, queries_2, {"node": "follower-9"}))]
        for thread in threads:
            thread.start()

        def admit(follower_id, report):
            if report["node"] != f"follower-{follower_id}":
                raise DecodeError("not its own", reason="node")

        started = time.monotonic()
        reports = leader.collect_reports(TIMEOUT_S, admit=admit)
        for thread in threads:
            thread.join()
        assert reports == {1: good}
        assert time.monotonic() - started < TIMEOUT_S / 2, "the query ends once every follower answered"
        assert leader.counters.snapshot()["rejected"] == {keys.REPORT: {"node": 1}}
