"""The device clock of one UAV process and the per-stage time records.

Two clocks (DESIGN section 7). Wall clock: what this machine really took. Device clock: what the
emulated onboard computer on its radio link would have taken. A `DeviceClock` advances only
through what the node tells it:
- a model's forward pass: by the device profile's latency for that model and input size;
- any other stage: by its wall time, or by a device time the node supplies (e.g. flying to a box);
- a received message: to max(own time, the message's delivery time from the link model).

Every stage gives a `StageTime` {wall_ms, device_ms, overrun}: overrun means the host took longer
than the device would have, so the host could not have kept real time there. With `Pace.REALTIME`
the wall clock follows the device clock: a stage that the host finished early sleeps for the rest
of its device time, less what earlier overruns put the wall clock behind (`lag_ms`), so a stage
the device counts inside another (the upsampling inside a forward pass, whose own device time is
0) is made up by the next stage's slack. An overrun is never hidden: it is flagged on its stage,
and what no later slack makes up stays as lag. A message the node waited for resets the lag: the
transport held it until its modelled delivery, so the node is back in step with its sender.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

from skyseg_edge.emulation.device import DeviceProfile
from skyseg_edge.emulation.link import Transfer

_MS_PER_S = 1000.0


class Pace(str, enum.Enum):
    """`off`: run as fast as the host can; `realtime`: each stage lasts at least its device time."""

    OFF = "off"
    REALTIME = "realtime"

    def __str__(self) -> str:  # the value, as the command line writes it
        return self.value


@dataclass(frozen=True)
class StageTime:
    """One stage of one frame on both clocks, in ms."""

    wall_ms: float
    device_ms: float

    @property
    def overrun(self) -> bool:
        """The host took longer than the device would have."""
        return self.wall_ms > self.device_ms

    def to_dict(self) -> dict[str, float | bool]:
        return {**asdict(self), "overrun": self.overrun}


def transit_time(transfer: Transfer, wall_ms: float) -> StageTime:
    """A message's transit as a stage: device time from the link model, `wall_ms` as measured."""
    return StageTime(wall_ms=wall_ms, device_ms=transfer.transit_ms)


@dataclass
class FrameTimes:
    """The stages of one frame, by name (e.g. `leader_inference`, `result_transit/follower-2`)."""

    stages: dict[str, StageTime] = field(default_factory=dict)

    def add(self, name: str, stage_time: StageTime) -> StageTime:
        if name in self.stages:
            raise ValueError(f"stage {name!r} recorded twice in one frame")
        self.stages[name] = stage_time
        return stage_time

    def __getitem__(self, name: str) -> StageTime:
        return self.stages[name]

    @property
    def overrun_stages(self) -> list[str]:
        return [name for name, stage_time in self.stages.items() if stage_time.overrun]

    def to_dict(self) -> dict[str, dict[str, float | bool]]:
        return {name: stage_time.to_dict() for name, stage_time in self.stages.items()}


class DeviceClock:
    """The device-clock time of one process (module docstring).

    `sleep_s` is the sleep used for pacing (injectable for tests).
    """

    def __init__(
        self,
        device: DeviceProfile,
        pace: Pace = Pace.OFF,
        start_ms: float = 0.0,
        sleep_s: Callable[[float], None] = time.sleep,
    ) -> None:
        self.device = device
        self.pace = Pace(pace)
        self._now_ms = start_ms
        self._sleep_s = sleep_s
        #: Under real-time pacing, how far the wall clock is behind this clock (ms, >= 0).
        self.lag_ms = 0.0

    def now_ms(self) -> float:
        """The device time now: the time to stamp on a message sent now."""
        return self._now_ms

    def _elapse(self, wall_ms: float, device_ms: float) -> StageTime:
        if wall_ms < 0 or device_ms < 0:
            raise ValueError(f"stage times must be >= 0, got wall {wall_ms} ms, device {device_ms} ms")
        self._now_ms += device_ms
        if self.pace is Pace.REALTIME:
            self.lag_ms += wall_ms - device_ms
            if self.lag_ms < 0:
                self._sleep_s(-self.lag_ms / _MS_PER_S)
                self.lag_ms = 0.0
        return StageTime(wall_ms=wall_ms, device_ms=device_ms)

    def compute(self, model_name: str, input_hw: tuple[int, int], wall_ms: float) -> StageTime:
        """A forward pass of `model_name` at `input_hw` = (H, W) that took `wall_ms` on the host."""
        return self._elapse(wall_ms, self.device.inference_ms(model_name, input_hw, wall_ms))

    def advance(self, wall_ms: float, device_ms: float | None = None) -> StageTime:
        """A stage without a device model: device time `device_ms`, or its wall time if None."""
        return self._elapse(wall_ms, wall_ms if device_ms is None else device_ms)

    def receive(self, delivery_ms: float) -> float:
        """A message delivered at device time `delivery_ms` is in hand; return the ms waited for it."""
        waited_ms = max(0.0, delivery_ms - self._now_ms)
        self._now_ms += waited_ms
        if waited_ms > 0:
            self.lag_ms = 0.0
        return waited_ms

    def rewind(self, to_ms: float) -> float:
        """Set the clock back to `to_ms` (a clock a wrong stamp pushed far ahead: the only way it
        ever goes back); the ms it went back."""
        back_ms = max(0.0, self._now_ms - to_ms)
        if back_ms > 0:
            self._now_ms = to_ms
            self.lag_ms = 0.0
        return back_ms

    @contextmanager
    def stage(
        self,
        name: str,
        frame: FrameTimes,
        model_name: str | None = None,
        input_hw: tuple[int, int] | None = None,
        device_ms: float | None = None,
    ) -> Iterator[None]:
        """Time the body on the wall clock and record it in `frame` under `name`.

        With `model_name` and `input_hw` the body is that model's forward pass (`compute`);
        otherwise it is a plain stage (`advance`, with `device_ms` if given).
        """
        if (model_name is None) != (input_hw is None):
            raise ValueError("a model stage needs both model_name and input_hw")
        if model_name is not None and device_ms is not None:
            raise ValueError("a model stage takes its device time from the device profile, not device_ms")
        started_s = time.perf_counter()
        yield
        wall_ms = (time.perf_counter() - started_s) * _MS_PER_S
        if model_name is not None and input_hw is not None:
            frame.add(name, self.compute(model_name, input_hw, wall_ms))
        else:
            frame.add(name, self.advance(wall_ms, device_ms))
