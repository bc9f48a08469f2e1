"""The mission's checks of well-formed messages (nodes/admission.py) and the per-lane Inbox."""

from __future__ import annotations

import dataclasses
import json
import queue

import numpy as np
import pytest

from skyseg_edge.config import MissionConfig
from skyseg_edge.nodes.admission import check_bnaggregate, check_bncall, check_bnstats, check_report, check_request, check_result, payload_limits
from skyseg_edge.protocol import BnAggregate, BnCall, BnStats, DecodeError, PatchRequest, RefinementResult, encode
from skyseg_edge.transport.counters import ByteCounters
from skyseg_edge.transport import Inbox, LivelinessEvent, Received, keys
from skyseg_edge.world import mission_world

CONFIG = MissionConfig(followers=3, first_scene=2)


@pytest.fixture(scope="module")
def world():
    return mission_world(CONFIG)


def real_request(world, frame_id=1, patch=(1, 0)) -> PatchRequest:
    index = CONFIG.first_scene + frame_id
    grid = world.setup.grid
    cell = world.cells(index)[patch[0] * grid[1] + patch[1]]
    return PatchRequest(frame_id=frame_id, follower_id=2, scene_index=index, patch=patch, grid=grid,
                        box=(cell.x0, cell.y0, cell.x1, cell.y1), box_gps=cell.to_gps(world.scene(index).geo),
                        capture_hw=world.setup.follower_hw, deadline_device_ms=100.0, participants=(1, 2, 3))


def reason_of(check, *args, **kwargs) -> str:
    with pytest.raises(DecodeError) as error:
        check(*args, **kwargs)
    return error.value.reason


def test_the_leaders_real_request_passes(world):
    check_request(real_request(world), world, CONFIG)


def test_every_field_of_a_request_is_checked_against_the_mission(world):
    real = real_request(world)
    other_cell = real_request(world, patch=(0, 1))
    one_point = (real.box_gps[0],) * 4
    cases = {
        "scene_index": dataclasses.replace(real, scene_index=len(world)),
        "frame_id": dataclasses.replace(real, frame_id=real.frame_id + 1),
        "grid": dataclasses.replace(real, grid=(3, 3)),
        "capture_hw": dataclasses.replace(real, capture_hw=(real.capture_hw[0], real.capture_hw[1] + 1)),
        "box": dataclasses.replace(real, box=other_cell.box),
        "box_gps": dataclasses.replace(real, box_gps=one_point),
        "participants": dataclasses.replace(real, participants=(2, 4)),
    }
    for reason, request in cases.items():
        assert reason_of(check_request, request, world, CONFIG) == reason
    assert reason_of(check_request, dataclasses.replace(real, box_gps=other_cell.box_gps), world, CONFIG) == "box_gps"


def result(world, frame_id: int, hw=None) -> RefinementResult:
    h, w = hw or world.setup.follower_hw
    return RefinementResult(frame_id=frame_id, follower_id=1, patch=(0, 0), labels=np.zeros((h, w), np.int16),
                            probabilities=np.zeros((h, w), np.float32))


def test_a_result_from_the_future_or_of_another_size_is_refused(world):
    check_result(result(world, 3), world, frame_id=3)
    check_result(result(world, 0), world, frame_id=3)  # late, not malformed: the leader counts it
    assert reason_of(check_result, result(world, 4), world, frame_id=3) == "frame_id"
    h, w = world.setup.follower_hw
    assert reason_of(check_result, result(world, 3, (h, w - 1)), world, frame_id=3) == "shape"


def stats(sender: int) -> BnStats:
    return BnStats(frame_id=0, sender_id=sender, layout_fingerprint="f", means=np.zeros(4, np.float16),
                   variances=np.ones(4, np.float16))


def test_bn_statistics_come_from_another_member():
    check_bnstats(stats(3), CONFIG, own_id=2)
    assert reason_of(check_bnstats, stats(2), CONFIG, own_id=2) == "sender_id"
    assert reason_of(check_bnstats, stats(4), CONFIG, own_id=2) == "sender_id"


def test_a_bn_aggregate_names_members_that_flew_its_frame():
    config = MissionConfig(followers=3, bn_topology="star")
    halves = np.zeros(2, dtype=np.float16)

    def aggregate(*contributors):
        return BnAggregate(frame_id=4, follower_id=1, contributors=contributors, layout_fingerprint="l",
                           means=halves, variances=halves)

    check_bnaggregate(aggregate(2, 3), config, participants=(1, 2, 3))
    check_bnaggregate(aggregate(3), config, participants=None)  # a frame this follower did not fly
    for contributors, participants, reason in (((2, 4), None, "contributors"), ((2, 3), (1, 2), "contributors")):
        with pytest.raises(DecodeError) as refused:
            check_bnaggregate(aggregate(*contributors), config, participants=participants)
        assert refused.value.reason == reason


def test_a_call_for_bn_statistics_is_for_statistics_the_follower_holds_or_has_yet_to_compute():
    call = BnCall(frame_id=4, follower_id=1)
    check_bncall(call, held_frame=4, served_frame=4)  # held
    check_bncall(call, held_frame=None, served_frame=3)  # the frame to come: a follower past the deadline
    check_bncall(call, held_frame=None, served_frame=None)
    for held_frame, served_frame in ((None, 4), (None, 5), (5, 5)):  # sent already
        with pytest.raises(DecodeError) as refused:
            check_bncall(call, held_frame=held_frame, served_frame=served_frame)
        assert refused.value.reason == "frame_id"


def test_a_followers_real_report_passes_and_a_report_the_summary_would_trip_on_is_refused():
    counters = ByteCounters()
    counters.record("sent", "bnstats", sender="follower-2", receiver="follower-1", frame_id=0,
                    data_bytes=71_488, payload_bytes=72_000)
    counters.record_malformed("patch", "box")
    real = {"node": "follower-2", "frames": 1, **counters.snapshot()}
    check_report(2, real)
    assert reason_of(check_report, 2, {**real, "node": "follower-3"}) == "node"
    assert reason_of(check_report, 2, {**real, "frames": -1}) == "frames"
    assert reason_of(check_report, 2, {**real, "malformed": {"patch": "1"}}) == "counters"
    assert reason_of(check_report, 2, {**real, "rejected": {"patch": 1}}) == "counters"
    assert reason_of(check_report, 2, {k: v for k, v in real.items() if k != "received"}) == "counters"
    bad_tally = json.loads(json.dumps(real))
    bad_tally["sent"]["by_type"]["bnstats"]["data_bytes"] = True
    assert reason_of(check_report, 2, bad_tally) == "counters"
    bad_frame = json.loads(json.dumps(real))
    bad_frame["sent"]["by_frame_link"]["0"] = {"follower-2->follower-1": {"messages": 1}}
    assert reason_of(check_report, 2, bad_frame) == "counters"


def test_payload_limits_admit_a_real_result_and_nothing_much_larger(world):
    limits = payload_limits(world, bn_channels=4)
    payload = encode(result(world, 0), swarm="skyseg", sender="follower-1")
    assert len(payload) <= limits[keys.RESULT] < 1.01 * len(payload)
    bn_payload = encode(stats(1), swarm="skyseg", sender="follower-1")
    assert len(bn_payload) <= limits[keys.BNSTATS]


def received(key: str) -> Received:
    return Received(key, b"x", 0)


def test_a_full_lane_refuses_only_its_own_kind_and_sender():
    inbox = Inbox({keys.BNSTATS: 2})
    flood, real = keys.bnstats_key("s", 1, 7), keys.bnstats_key("s", 1, 2)
    inbox.put_nowait(received(flood))
    inbox.put_nowait(received(flood))
    with pytest.raises(queue.Full):
        inbox.put_nowait(received(flood))
    inbox.put_nowait(received(real))
    inbox.put_nowait(received(keys.result_key("s", 3)))
    assert inbox.qsize() == 4


def test_lanes_are_served_in_turn():
    inbox = Inbox()
    for _ in range(3):
        inbox.put_nowait(received(keys.bnstats_key("s", 1, 7)))
    inbox.put_nowait(received(keys.bnstats_key("s", 1, 2)))
    inbox.put_nowait(LivelinessEvent("follower", 2, True, 0))
    taken = [inbox.get_nowait() for _ in range(3)]
    assert [getattr(item, "key", "alive") for item in taken] == [
        keys.bnstats_key("s", 1, 7), keys.bnstats_key("s", 1, 2), "alive"]
    with pytest.raises(queue.Empty):
        Inbox().get(timeout=0.01)


def test_an_inbox_opens_a_bounded_number_of_lanes():
    inbox = Inbox(max_lanes=2)
    inbox.put_nowait(received(keys.result_key("s", 1)))
    inbox.put_nowait(received(keys.result_key("s", 2)))
    with pytest.raises(queue.Full):
        inbox.put_nowait(received(keys.result_key("s", 3)))
