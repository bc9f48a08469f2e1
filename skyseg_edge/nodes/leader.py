"""The leader process: segment the wide view, ask followers for detail, fuse what comes back.

Per frame t (DESIGN section 1):
1. capture the scene's wide low-definition view; SegFormer-B1 with LN adaptation gives the
   coarse map and the attention maps; the coarse result is upsampled to the fused grid;
2. select the top-k cells (k = followers alive now) and send each follower its PatchRequest;
3. wait for the refinements until all arrived, their followers vanished, or `deadline_ms` passed;
4. fuse what arrived (a missing box keeps the coarse result and marks the frame degraded) and
   write the frame record and picture.

Step 1 is `capture_frame`, step 2 `send_frame`, steps 3-4 `finish_frame`. Unpipelined, frame
t+1 is captured once frame t is finished. With `--pipeline` frame t+1's capture and forward pass
run on a thread of their own, the device's accelerator, while the leader collects and fuses
frame t, timed to end when frame t is expected to be fused (`next_capture_device_ms`); frame
t+1's cells are selected and sent once frame t is fused. A frame's wait, its
deadline and the results it accepts are the same either way.

Every captured frame gets a fused output. Results of an older frame are counted late and
dropped; messages that fail the codec's or the mission's checks (`nodes/admission.py`) are
counted with their reason and dropped. Only the swarm's followers 1..N count (the Transport
ignores other ids). A follower that vanishes (liveliness) gets no more cells, one that comes
back gets cells again. A follower that is alive but missed a frame's deadline is silent: it gets
no cells, so it costs one deadline and not one per frame, until it answers (its late result
arrives) or `SILENT_PROBE_FRAMES` frames have passed, when it is given a cell again.

After the last frame the leader asks every follower for its report over Zenoh
(`follower_reports`), so its summary holds the followers' counters (the BN statistics that go
follower to follower) whoever started the processes.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skyseg_edge.atomic import write_json_atomic
from skyseg_edge.emulation import DeviceClock, FrameTimes, Pace, StageTime
from skyseg_edge.metrics import confusion_matrix, mean_iou
from skyseg_edge.nodes import stages
from skyseg_edge.nodes.admission import check_report, check_result
from skyseg_edge.nodes.pictures import PictureWriter, follower_colour, frame_picture
from skyseg_edge.nodes.records import FrameLog, counter_delta, counter_totals, throughput
from skyseg_edge.config import MissionConfig
from skyseg_edge.data import Box, GeoReference
from skyseg_edge.pipeline import (LeaderForward, LeaderModel, LeaderOutput, SelectedCell, SelectionConfig,
                                 assign_cells, fuse_frame, leader_forward, select_cells, selection_rng)
from skyseg_edge.progress import Progress
from skyseg_edge.protocol import PatchRequest, RefinementResult
from skyseg_edge.transport import FOLLOWER, Delivery, Inbox, LivelinessEvent, Transport
from skyseg_edge.transport.keys import node_name

log = logging.getLogger(__name__)

POLL_S = 0.02
#: How far past the leader's clock plus the deadline a result's device send stamp may be: a
#: follower's clock follows the leader's requests, so a real result is never stamped beyond it.
MAX_RESULT_LEAD_MS = 30_000.0
#: Frames a silent follower goes without cells before it is given one again.
SILENT_PROBE_FRAMES = 5
#: How long the leader waits for the followers' reports at the end of the mission: a follower
#: answers once its peers' statistics of its last frame are in (at most --peer-wait-ms, 5 s).
REPORT_WAIT_S = 10.0


@dataclass
class Captured:
    """A frame captured and segmented (`LeaderNode.capture_frame`, step 1). Times:
    `started_wall_s` / `done_wall_s` are `time.perf_counter()` at its capture and at the end of
    its forward pass, `started_device_ms` / `done_device_ms` the device clock then; `times` holds
    its stages so far."""

    frame_id: int
    scene_index: int
    #: The leader's capture, (H_L, W_L, 3) uint8, and the scene's ground truth on the fused grid.
    image: np.ndarray
    ground_truth: np.ndarray | None
    #: The selection grid's cells in scene pixels and on the fused grid, row-major.
    cells: list[Box]
    fused_boxes: list[Box]
    geo: GeoReference
    forward: LeaderForward
    times: FrameTimes
    started_wall_s: float
    started_device_ms: float
    done_wall_s: float
    done_device_ms: float


@dataclass
class FlyingFrame:
    """A frame whose patch requests are out (`LeaderNode.send_frame`, step 2) and that is not
    yet fused (`LeaderNode.finish_frame`): what its finish needs. `deadline_wall_s` is the
    `time.monotonic()` at which its wait ends on the wall clock."""

    captured: Captured
    output: LeaderOutput
    #: The cell of each follower given one: follower id -> cell.
    assignment: dict[int, SelectedCell]
    followers_alive: list[int]
    followers_flying: list[int]
    #: Late results (of earlier frames) taken before its selection.
    late: int
    #: The device time its requests were out, where its finish (collection and fusion) begins.
    sent_device_ms: float
    deadline_device_ms: float
    deadline_wall_s: float


@dataclass
class Collected:
    """What one frame's wait brought: the results in time (by follower), late results, the
    followers that answered (in time or not), and whether the wait ran to the deadline."""

    arrivals: dict[int, Delivery] = field(default_factory=dict)
    late: int = 0
    answered: set[int] = field(default_factory=set)
    past_deadline: bool = False


class LeaderNode:
    """The leader UAV of one mission of `frames` frames."""

    def __init__(self, world, model: LeaderModel, transport: Transport, clock: DeviceClock, *,
                 config: MissionConfig, frames: int, deadline_ms: float, out_dir: Path | None,
                 pictures: bool = True, show_progress: bool = True, recorder=None, live=None, bn_hub=None,
                 pipeline: bool = False):
        self.world = world
        self.model = model
        self.transport = transport
        self.clock = clock
        self.config = config
        self.frames = frames
        self.followers_expected = config.followers
        self.deadline_s = deadline_ms / 1000.0
        self.out_dir = out_dir
        self.show_progress = show_progress
        self.inbox = Inbox()
        self.alive: set[int] = set()
        #: Followers alive but silent: follower id -> the frame since which it gets no cells.
        self.silent: dict[int, int] = {}
        self.log = FrameLog(out_dir)
        self.pictures = PictureWriter() if pictures and out_dir is not None else None
        #: A `MissionRecorder` that gets every frame's viewer channels (`--record`), or None.
        self.recorder = recorder
        #: A `LiveView` that follows the mission (`--web`), or None.
        self.live = live
        #: The star BN topology's `BnHub` (`--bn-topology star`), or None.
        self.bn_hub = bn_hub
        self.confusion = np.zeros((model.num_classes, model.num_classes), dtype=np.int64)
        self.selection = SelectionConfig.of_mission(config)
        #: The leader's byte counters at the last frame record, for the record's `leader_bytes`.
        self._counted: dict | None = None
        #: The device time of the last frame record, where the record's `radio` window starts.
        self._radio_since_ms: float | None = None
        #: `--pipeline`: frame t+1 is captured and segmented while frame t is finished.
        self.pipeline = pipeline
        #: The newest frame whose requests are out: results of later frames are refused.
        self._newest_sent = -1
        #: (perf_counter s, device ms) at the first frame's capture and at the last fusion.
        self._first_capture: tuple[float, float] | None = None
        self._last_fusion: tuple[float, float] | None = None
        #: Device ms of the last capture and forward pass, and of the last frame's finish (from its
        #: requests out to its fusion; None after a frame that waited to its deadline).
        self._forward_device_ms: float | None = None
        self._finish_device_ms: float | None = None

    # -- intake --------------------------------------------------------------------------

    def _take(self, timeout_s: float) -> object | None:
        """The next inbox item (None if none came within `timeout_s`); a follower's liveliness
        event is applied here before it is returned."""
        try:
            item = self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if isinstance(item, LivelinessEvent) and item.role == FOLLOWER:
            (self.alive.add if item.joined else self.alive.discard)(item.node_id)
            self.silent.pop(item.node_id, None)
            if item.joined:
                self.transport.prepare_publishers([item.node_id])
            log.info("follower %d %s", item.node_id, "joined" if item.joined else "left")
        return item

    def _flying(self, frame_id: int) -> list[int]:
        """The followers given cells in frame `frame_id`: the alive ones but the silent, each
        silent one again once `SILENT_PROBE_FRAMES` frames have passed."""
        for follower_id, since in list(self.silent.items()):
            if frame_id - since >= SILENT_PROBE_FRAMES:
                del self.silent[follower_id]
                log.info("follower %d has been silent since frame %d: giving it a cell again", follower_id, since)
        return sorted(self.alive - set(self.silent))

    def write_status(self, state: str, reason: str | None = None) -> None:
        """`status.json` in the output folder, for whoever watches the mission (the swarm
        launcher): `waiting` (with the followers alive), `flying`, then `done` once every output
        is written, or `failed` with the reason."""
        if self.live is not None:
            self.live.set_state(state, self.alive)
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        status = {"state": state, "alive": sorted(self.alive), "expected": self.followers_expected}
        write_json_atomic(self.out_dir / "status.json", status | ({"reason": reason} if reason else {}))

    def wait_for_followers(self, stop: threading.Event, timeout_s: float) -> set[int]:
        """Wait until the expected followers are alive (or `timeout_s`); the ones alive."""
        deadline = time.monotonic() + timeout_s
        self.write_status("waiting")
        while len(self.alive) < self.followers_expected and time.monotonic() < deadline and not stop.is_set():
            item = self._take(POLL_S)
            if isinstance(item, LivelinessEvent):
                self.write_status("waiting")
            elif item is not None:
                self._decode_result(item)
        if len(self.alive) < self.followers_expected:
            log.warning("%d of %d followers alive after %.0f s; flying with those",
                        len(self.alive), self.followers_expected, timeout_s)
        return set(self.alive)

    # -- one frame -----------------------------------------------------------------------

    def _decode_result(self, item) -> Delivery | None:
        """A result checked against the newest frame whose requests are out (`check_result`); a
        silent follower that sent it answers again."""
        delivery = self.transport.decode(item, num_classes=self.model.num_classes,
                                         admit=functools.partial(check_result, world=self.world,
                                                                 frame_id=self._newest_sent),
                                         sent_before_device_ms=self.clock.now_ms() + self.deadline_s * 1000.0
                                         + MAX_RESULT_LEAD_MS)
        if delivery is not None and self.silent.pop(delivery.message.follower_id, None) is not None:
            log.info("follower %d answers again", delivery.message.follower_id)
        return delivery

    def _take_between_frames(self) -> int:
        """What arrived since the last frame's wait: liveliness applied, results counted (they
        are of earlier frames); the number of late results."""
        late = 0
        while (item := self._take(0)) is not None:
            if not isinstance(item, LivelinessEvent) and self._decode_result(item) is not None:
                late += 1
        return late

    def _collect(self, flying: FlyingFrame, stop: threading.Event) -> Collected:
        """Refinements of frame `flying` until all arrived, their followers left, or the deadline.

        The deadline is judged on the device clock (a result the radio delivers after
        `deadline_device_ms` is late, however early it reached this host), and on the wall clock
        as the safety net (`deadline_ms` after the frame's requests were sent).
        """
        frame_id, assignment = flying.captured.frame_id, flying.assignment
        pending = set(assignment)
        collected = Collected()
        while pending and not stop.is_set() and time.monotonic() < flying.deadline_wall_s:
            item = self._take(POLL_S)
            if item is None:
                continue
            if isinstance(item, LivelinessEvent):
                if not item.joined and item.node_id in pending:
                    pending.discard(item.node_id)
                continue
            delivery = self._decode_result(item)
            if delivery is None:
                continue
            result: RefinementResult = delivery.message
            cell = assignment.get(result.follower_id)
            if result.frame_id != frame_id or result.follower_id not in pending:
                collected.late += 1
                log.info("dropped a late result of frame %d from follower %d", result.frame_id, result.follower_id)
                continue
            if result.patch != (cell.row, cell.col):
                log.warning("follower %d answered patch %s, asked %s; dropped",
                            result.follower_id, result.patch, (cell.row, cell.col))
                continue
            pending.discard(result.follower_id)
            collected.answered.add(result.follower_id)
            if delivery.delivery_device_ms > flying.deadline_device_ms:
                collected.late += 1
                collected.past_deadline = True
                log.info("follower %d's result of frame %d is delivered %.0f ms past the deadline (device clock)",
                         result.follower_id, frame_id, delivery.delivery_device_ms - flying.deadline_device_ms)
                continue
            collected.arrivals[result.follower_id] = delivery
        collected.past_deadline |= bool(pending - collected.answered) and not stop.is_set()
        return collected

    def capture_frame(self, frame_id: int, started_device_ms: float) -> Captured:
        """Step 1 of frame `frame_id`, begun at device time `started_device_ms`: the capture and
        the forward pass, with their stage times. It does not touch the leader's clock, inbox or
        transport, so that under --pipeline it runs on its own thread while the leader finishes
        the previous frame; under --pace realtime that thread first sleeps until the device
        clock reaches `started_device_ms` (`next_capture_device_ms`), and after the pass sleeps
        out the device time the host did not take."""
        index = self.config.first_scene + frame_id
        setup = self.world.setup
        if self.pipeline and self.clock.pace is Pace.REALTIME:
            time.sleep(max(0.0, started_device_ms - self.clock.now_ms()) / 1000.0)
        started_wall = time.perf_counter()
        if self._first_capture is None:
            self._first_capture = (started_wall, started_device_ms)
        image = self.world.leader_image(index)
        captured_wall = time.perf_counter()
        forward = leader_forward(self.model, image, fused_hw=setup.fused_hw, attention=self.selection.uses_attention)
        times = FrameTimes()
        times.add(stages.LEADER_CAPTURE, StageTime((captured_wall - started_wall) * 1000.0, stages.CAPTURE_DEVICE_MS))
        times.add(stages.LEADER_INFERENCE, StageTime(forward.inference_wall_ms, self.clock.device.inference_ms(
            self.model.checkpoint.model_name, image.shape[:2], forward.inference_wall_ms)))
        times.add(stages.UPSAMPLE, StageTime(forward.upsample_wall_ms, stages.INCLUDED_IN_INFERENCE_MS))
        device_ms = sum(times[name].device_ms for name in stages.CAPTURE_STAGES)
        if self.pipeline and self.clock.pace is Pace.REALTIME:
            time.sleep(max(0.0, device_ms / 1000.0 - (time.perf_counter() - started_wall)))
        return Captured(
            frame_id=frame_id, scene_index=index, image=image, ground_truth=self.world.ground_truth(index),
            cells=self.world.cells(index), fused_boxes=self.world.fused_boxes(index), geo=self.world.scene(index).geo,
            forward=forward, times=times, started_wall_s=started_wall, started_device_ms=started_device_ms,
            done_wall_s=time.perf_counter(), done_device_ms=started_device_ms + device_ms,
        )

    def _book_capture(self, captured: Captured) -> None:
        """The leader's clock through the capture and forward pass of `captured`. Unpipelined
        they ran now, on the leader's clock; under --pipeline on the device's accelerator while
        the leader finished the previous frame: the clock waits for the pass to be done, and how
        long the done pass waited for that finish is the frame's `previous_frame` stage."""
        times = captured.times
        self._forward_device_ms = captured.done_device_ms - captured.started_device_ms
        if not self.pipeline:
            # The upsampling is inside the forward pass on the device: paced before it, so that
            # under --pace realtime the pass's device time covers both.
            for name in (stages.LEADER_CAPTURE, stages.UPSAMPLE, stages.LEADER_INFERENCE):
                self.clock.advance(times[name].wall_ms, times[name].device_ms)
            return
        self.clock.receive(captured.done_device_ms)
        times.add(stages.PREVIOUS_FRAME, StageTime(max(0.0, time.perf_counter() - captured.done_wall_s) * 1000.0,
                                                   self.clock.now_ms() - captured.done_device_ms))

    def next_capture_device_ms(self) -> float:
        """Under --pipeline, the device time at which the next frame's capture begins, the
        current frame's requests just out: as late as lets its forward pass end when the current
        frame is expected to be fused (its finish taking as long as the last frame's), so that
        the captured frame waits for nothing and its e2e stays that of an unpipelined frame. Now
        where the forward pass is the longer (the leader sets the pace), and before a frame has
        been finished in time."""
        now_ms = self.clock.now_ms()
        if self._finish_device_ms is None or self._forward_device_ms is None:
            return now_ms
        return now_ms + max(0.0, self._finish_device_ms - self._forward_device_ms)

    def send_frame(self, captured: Captured) -> FlyingFrame:
        """Step 2 of a captured frame: the cells selected (k = the followers flying now) and the
        patch requests sent; the frame flies until `finish_frame`."""
        frame_id, index, times = captured.frame_id, captured.scene_index, captured.times
        setup = self.world.setup
        self._book_capture(captured)
        late = self._take_between_frames()
        alive = sorted(self.alive)
        live = self._flying(frame_id)
        output = select_cells(captured.forward, grid=setup.grid, k=min(len(live), setup.grid[0] * setup.grid[1]),
                              selection=self.selection, rng=selection_rng(self.config.seed, frame_id))
        times.add(stages.SELECTION, self.clock.advance(output.timings_ms["selection_ms"]))

        assignment = assign_cells(output.cells, live)
        deadline_device_ms = self.clock.now_ms() + self.deadline_s * 1000.0
        if self.bn_hub is not None:
            self.bn_hub.expect(frame_id, tuple(sorted(assignment)))
        with self.clock.stage(stages.REQUEST_SEND, times):
            for follower_id, cell in assignment.items():
                box = captured.cells[cell.index(setup.grid)]
                request = PatchRequest(
                    frame_id=frame_id, follower_id=follower_id, scene_index=index, patch=(cell.row, cell.col),
                    grid=setup.grid, box=(box.x0, box.y0, box.x1, box.y1), box_gps=box.to_gps(captured.geo),
                    capture_hw=setup.follower_hw,
                    deadline_device_ms=deadline_device_ms,
                    participants=tuple(sorted(assignment)),
                )
                self.transport.send_patch_request(request, sent_device_ms=self.clock.now_ms())
        self._newest_sent = frame_id
        return FlyingFrame(captured=captured, output=output, assignment=assignment, followers_alive=alive,
                           followers_flying=live, late=late, sent_device_ms=self.clock.now_ms(),
                           deadline_device_ms=deadline_device_ms, deadline_wall_s=time.monotonic() + self.deadline_s)

    def finish_frame(self, flying: FlyingFrame, stop: threading.Event) -> dict:
        """Steps 3-4 of a frame in flight: its results collected and fused, its record (the
        returned dict, also in `log`) and picture written."""
        captured, assignment, output = flying.captured, flying.assignment, flying.output
        frame_id, index, times = captured.frame_id, captured.scene_index, captured.times
        setup = self.world.setup
        wait_started = time.perf_counter()
        collected = self._collect(flying, stop)
        arrivals = collected.arrivals
        late = flying.late + collected.late
        for follower_id in set(assignment) - collected.answered:
            if follower_id in self.alive:
                self.silent[follower_id] = frame_id
                log.warning("follower %d missed the deadline of frame %d: no cells until it answers",
                            follower_id, frame_id)
        wait_wall_ms = (time.perf_counter() - wait_started) * 1000.0
        # On the device clock the leader waited for the last result in time, or to the deadline
        # (nothing where it came while the leader started the next frame, under --pipeline).
        waited_until_ms = max((a.delivery_device_ms for a in arrivals.values()), default=0.0)
        wait_device_ms = self.clock.receive(flying.deadline_device_ms if collected.past_deadline else waited_until_ms)
        times.add(stages.RESULT_WAIT, StageTime(wait_wall_ms, wait_device_ms))
        if self.bn_hub is not None:  # results first: the participants' BN statistics only now
            self.bn_hub.call(frame_id, sent_device_ms=self.clock.now_ms())
        for follower_id, arrival in sorted(arrivals.items()):
            follower = node_name(FOLLOWER, follower_id)
            timings = arrival.message.timings_ms  # optional: a stage the follower did not time is left out
            for stage in stages.FOLLOWER_STAGES:
                wall_ms, device_ms = timings.get(f"{stage}_wall_ms"), timings.get(f"{stage}_device_ms")
                if wall_ms is not None and device_ms is not None:
                    times.add(f"{stage}/{follower}", StageTime(wall_ms, device_ms))
            times.add(f"{stages.RESULT_TRANSIT}/{follower}", StageTime(arrival.wall_transit_ms, arrival.device_transit_ms))

        with self.clock.stage(stages.FUSION, times):
            refinements = {i: (a.message.labels, a.message.probabilities) for i, a in arrivals.items()}
            fused = fuse_frame(output, assignment, refinements, captured.fused_boxes, setup.grid,
                               self.config.fusion)
        self._last_fusion = (time.perf_counter(), self.clock.now_ms())
        # A frame that waited to its deadline says nothing about how long the next one will take.
        self._finish_device_ms = None if collected.past_deadline else self._last_fusion[1] - flying.sent_device_ms
        times.add(stages.E2E, StageTime((self._last_fusion[0] - captured.started_wall_s) * 1000.0,
                                        self._last_fusion[1] - captured.started_device_ms))

        ground_truth = captured.ground_truth
        confusion = confusion_matrix(fused.labels, ground_truth, self.model.num_classes)
        self.confusion += confusion
        degraded = len(arrivals) < len(assignment) or len(flying.followers_flying) < self.followers_expected
        counters = self.transport.counters.snapshot()
        counted = counter_totals(counters)
        recorded_device_ms = self.clock.now_ms()
        radio_since_ms = captured.started_device_ms if self._radio_since_ms is None else self._radio_since_ms
        record = {
            "frame": frame_id,
            "scene_index": index,
            "degraded": degraded,
            "followers_alive": flying.followers_alive,
            "followers_flying": flying.followers_flying,
            "cells": [{"follower": fid, "row": c.row, "col": c.col, "score": round(c.score, 6),
                       "arrived": fid in arrivals} for fid, c in assignment.items()],
            "stages": times.to_dict(),
            "overrun_stages": times.overrun_stages,
            "bytes": counters["sent"]["by_frame"].get(str(frame_id), {}),
            "bytes_received": counters["received"]["by_frame"].get(str(frame_id), {}),
            # Every byte the leader sent or received since the previous record (late results of
            # earlier frames included), by type and by link: the records sum to the summary's.
            "leader_bytes": counter_delta(counted, self._counted),
            # How busy each of the leader's radio channels was since the previous record, on the
            # device clock (emulation/airtime.py); {} without a radio model.
            "radio": self.transport.radio_busy(radio_since_ms, recorded_device_ms),
            "late_results": late,
            "miou": round(100 * mean_iou(confusion), 2),
            "fused_shape": list(fused.labels.shape),
            "fused_sha256": hashlib.sha256(np.ascontiguousarray(fused.labels).tobytes()).hexdigest(),
        }
        self._counted = counted
        self._radio_since_ms = recorded_device_ms
        self.log.add(record)
        boxes = []
        for fid, cell in assignment.items():
            box = captured.fused_boxes[cell.index(setup.grid)]
            boxes.append((fid, (box.x0, box.y0, box.x1, box.y1), fid in arrivals))
        coloured = [(*box, follower_colour(box[0])) for box in boxes]
        if self.recorder is not None:  # encoded on the recorder's thread
            self.recorder.frame(record, captured.image, output.coarse_labels, fused.labels, coloured, self.model.num_classes)
        if self.live is not None:  # encoded on the server's thread, when a page asks
            self.live.update(record, fused.labels, coloured, self.model.num_classes)
        if self.pictures is not None:
            title = f"frame {frame_id}  scene {index}  mIoU {record['miou']:.1f}%" + ("  DEGRADED" if degraded else "")
            self.pictures.submit(self.out_dir / "frames" / f"frame-{frame_id:05d}.png", frame_picture,
                                 captured.image, output.coarse_labels, fused.labels, ground_truth, boxes, title)
        return record

    def follower_reports(self, stop: threading.Event, timeout_s: float = REPORT_WAIT_S) -> dict[int, dict]:
        """Every member's own report (counters of everything it sent and received), asked over
        Zenoh at the end of the mission (`Transport.collect_reports`, checked by
        `check_report`); a follower that does not answer is named in the log (and the summary).
        The star's hub serves until the reports are in (a follower answers once it has its
        aggregate of the last frame), then stops."""
        try:
            if stop.is_set():
                return {}
            reports = self.transport.collect_reports(timeout_s, stop, admit=check_report)
        finally:
            if self.bn_hub is not None:
                self.bn_hub.close()
        missing = [node_name(FOLLOWER, i) for i in self.config.follower_ids if i not in reports]
        if missing:
            log.warning("no report from %s within %.0f s: their counters are not in the summary",
                        ", ".join(missing), timeout_s)
        return reports

    def run(self, stop: threading.Event, wait_timeout_s: float) -> list[dict]:
        """Fly the mission; the frame records.

        Unpipelined, frame t is captured, sent and finished before frame t+1 is captured. With
        `pipeline`, frame t+1's capture and forward pass run on a thread of their own (the
        device's accelerator) while the leader finishes frame t: its results collected and
        fused; then frame t+1 is sent. Frame t+1's capture begins at `next_capture_device_ms`. One frame's requests are out at a time either way.
        """
        self.transport.subscribe_results(self.inbox)
        self.transport.subscribe_liveliness(self.inbox)
        if self.bn_hub is not None:
            self.bn_hub.start()
        self.transport.announce()
        self.wait_for_followers(stop, wait_timeout_s)
        self.write_status("flying")
        accelerator = ThreadPoolExecutor(1, thread_name_prefix="leader-forward") if self.pipeline else None
        try:
            with Progress(self.frames, "mission", enabled=self.show_progress) as bar:

                def finish(flying: FlyingFrame) -> None:
                    record = self.finish_frame(flying, stop)
                    overruns = sum(1 for r in self.log.records if r["overrun_stages"]) if self.clock.pace is Pace.REALTIME else 0
                    bar.update(1, mIoU=record["miou"], followers=len(record["followers_alive"]),
                               degraded=sum(r["degraded"] for r in self.log.records),
                               **({"overruns": overruns} if overruns else {}))

                flying: FlyingFrame | None = None
                for frame_id in range(self.frames):
                    if stop.is_set():
                        break
                    if accelerator is None:
                        captured = self.capture_frame(frame_id, self.clock.now_ms())
                    else:  # frame t+1 segmented while frame t is finished
                        ahead = accelerator.submit(self.capture_frame, frame_id, self.next_capture_device_ms())
                        if flying is not None:
                            finish(flying)
                        captured = ahead.result()
                    flying = self.send_frame(captured)
                    if accelerator is None:
                        finish(flying)
                        flying = None
                if flying is not None:  # every captured frame gets a fused output
                    finish(flying)
        finally:
            if accelerator is not None:
                accelerator.shutdown(wait=True)
            if self.pictures is not None:
                self.pictures.close()
            self.log.close()
        return self.log.records

    def throughput(self) -> dict:
        """The mission's frames per second on both clocks, over the span from the first frame's
        capture to the last frame's fusion (`records.throughput`)."""
        if self._first_capture is None or self._last_fusion is None:
            return throughput(len(self.log.records), device_span_ms=0.0, wall_span_ms=0.0)
        return throughput(len(self.log.records),
                          device_span_ms=self._last_fusion[1] - self._first_capture[1],
                          wall_span_ms=(self._last_fusion[0] - self._first_capture[0]) * 1000.0)
