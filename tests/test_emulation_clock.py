"""The device clock: model stages, plain stages, receipts, pacing and overrun flags."""

from __future__ import annotations

import pytest

from skyseg_edge.emulation.clock import DeviceClock, FrameTimes, Pace, StageTime, transit_time
from skyseg_edge.emulation.device import get_device_profile
from skyseg_edge.emulation.link import LinkModel, parse_link_profile

SDD_HW = (400, 600)


class RecordingSleep:
    def __init__(self) -> None:
        self.slept_s: list[float] = []

    def __call__(self, seconds: float) -> None:
        self.slept_s.append(seconds)


def test_compute_advances_by_the_device_latency_not_the_wall_time():
    clock = DeviceClock(get_device_profile("tx2-maxn"))
    stage = clock.compute("segformer-b1", SDD_HW, wall_ms=450.0)
    assert stage.device_ms == pytest.approx(374.333)
    assert clock.now_ms() == pytest.approx(374.333)
    assert stage.overrun  # the host took 450 ms for a 374 ms device stage


def test_host_profile_clock_follows_the_wall_time():
    clock = DeviceClock(get_device_profile("host"))
    stage = clock.compute("deeplabv3plus-mobilenetv2", SDD_HW, wall_ms=250.0)
    assert (stage.device_ms, stage.overrun, clock.now_ms()) == (250.0, False, 250.0)


def test_plain_stage_uses_wall_time_or_the_given_device_time():
    clock = DeviceClock(get_device_profile("tx2-maxn"), start_ms=100.0)
    assert clock.advance(wall_ms=3.0) == StageTime(wall_ms=3.0, device_ms=3.0)
    assert clock.advance(wall_ms=0.5, device_ms=40.0) == StageTime(wall_ms=0.5, device_ms=40.0)
    assert clock.now_ms() == pytest.approx(143.0)


def test_receive_moves_the_clock_to_the_delivery_time_never_back():
    clock = DeviceClock(get_device_profile("tx2-maxn"), start_ms=500.0)
    assert clock.receive(620.0) == pytest.approx(120.0)
    assert clock.now_ms() == 620.0
    assert clock.receive(300.0) == 0.0
    assert clock.now_ms() == 620.0


def test_realtime_pacing_sleeps_the_rest_of_a_fast_stage():
    sleep = RecordingSleep()
    clock = DeviceClock(get_device_profile("tx2-maxn"), pace=Pace.REALTIME, sleep_s=sleep)
    stage = clock.compute("deeplabv3plus-mobilenetv2", SDD_HW, wall_ms=72.614)
    assert sleep.slept_s == [pytest.approx(0.1)]
    assert not stage.overrun


def test_an_overrun_is_flagged_and_never_slept_away():
    sleep = RecordingSleep()
    clock = DeviceClock(get_device_profile("tx2-maxn"), pace=Pace.REALTIME, sleep_s=sleep)
    stage = clock.compute("deeplabv3plus-mobilenetv2", SDD_HW, wall_ms=900.0)
    assert sleep.slept_s == []
    assert stage.overrun and stage.wall_ms == 900.0 and stage.device_ms == pytest.approx(172.614)
    assert stage.to_dict() == {"wall_ms": 900.0, "device_ms": pytest.approx(172.614), "overrun": True}


def test_no_pacing_never_sleeps():
    sleep = RecordingSleep()
    clock = DeviceClock(get_device_profile("tx2-maxn"), sleep_s=sleep)
    clock.compute("segformer-b1", SDD_HW, wall_ms=1.0)
    assert sleep.slept_s == []


def test_stage_context_records_wall_and_device_time():
    clock = DeviceClock(get_device_profile("tx2-maxn"))
    frame = FrameTimes()
    with clock.stage("leader_inference", frame, model_name="segformer-b1", input_hw=SDD_HW):
        pass
    with clock.stage("capture", frame, device_ms=25.0):
        pass
    with clock.stage("selection", frame):
        pass
    assert frame["leader_inference"].device_ms == pytest.approx(374.333)
    assert frame["capture"].device_ms == 25.0
    assert frame["selection"].device_ms == frame["selection"].wall_ms < 50.0
    assert frame.overrun_stages == []
    assert list(frame.to_dict()) == ["leader_inference", "capture", "selection"]


def test_stage_context_misuse_is_an_error():
    clock = DeviceClock(get_device_profile("tx2-maxn"))
    frame = FrameTimes()
    with pytest.raises(ValueError, match="both model_name and input_hw"):
        with clock.stage("x", frame, model_name="segformer-b1"):
            pass
    with clock.stage("fusion", frame):
        pass
    with pytest.raises(ValueError, match="recorded twice"):
        with clock.stage("fusion", frame):
            pass


def test_a_failing_stage_is_not_recorded():
    clock = DeviceClock(get_device_profile("tx2-maxn"))
    frame = FrameTimes()
    with pytest.raises(RuntimeError):
        with clock.stage("fusion", frame):
            raise RuntimeError("boom")
    assert frame.stages == {} and clock.now_ms() == 0.0


def test_transit_stage_takes_its_device_time_from_the_link_model():
    links = LinkModel(parse_link_profile("rate=24mbit,latency=2ms"))
    transfer = links.schedule("follower-1", "leader", 1_440_000, send_ms=547.0)
    stage = transit_time(transfer, wall_ms=3.5)
    assert stage.device_ms == pytest.approx(482.0)
    assert not stage.overrun


def test_realtime_pacing_makes_up_an_overrun_with_the_next_stages_slack():
    sleep = RecordingSleep()
    clock = DeviceClock(get_device_profile("tx2-maxn"), pace=Pace.REALTIME, sleep_s=sleep)
    assert clock.advance(80.0, device_ms=0.0).overrun  # e.g. upsampling, inside the forward pass on the device
    clock.advance(100.0, device_ms=300.0)
    assert sleep.slept_s == [pytest.approx(0.120)], "300 ms on the device, 180 ms on the wall"
    clock.advance(500.0, device_ms=200.0)
    assert sleep.slept_s == [pytest.approx(0.120)] and clock.lag_ms == pytest.approx(300.0)
    clock.receive(clock.now_ms() + 50.0)  # a message held until its delivery: in step again
    clock.advance(100.0, device_ms=150.0)
    assert sleep.slept_s[-1] == pytest.approx(0.050)


def test_a_clock_pushed_far_ahead_can_be_set_back():
    clock = DeviceClock(get_device_profile("tx2-maxn"))
    clock.receive(1e300)  # a wrong stamp
    assert clock.rewind(500.0) == pytest.approx(1e300)
    assert clock.now_ms() == 500.0
    assert clock.rewind(900.0) == 0.0 and clock.now_ms() == 500.0, "never forward"
