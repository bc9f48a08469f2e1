"""The follower process: fly to the box the leader asks for, refine it, share BN statistics.

Per patch request (frame t):
1. the request arrives with its device-clock delivery through this node's radio (the
   transport applies the radio model on both sides);
2. before computing frame t, the follower waits (at most --peer-wait-ms) until it holds the BN
   statistics of its previous frame from every other follower that refined that frame, so the
   statistics it adapts with do not depend on network timing (see `pipeline.py`); in the star
   BN topology (`--bn-topology star`, `adapt/star.py`) it waits for the leader's mean of them;
3. it turns the GPS corners back into a box, captures it, segments it with the peers'
   statistics of earlier frames, sends the refinement to the leader, then its own statistics to
   each other participant of frame t (results first: the result path never waits for peers);
   in the star it holds them until the leader calls for them (`protocol.BnCall`, once the
   frame's results are in, so that they never share the leader's radio with a result of the
   frame), and sends them once to the leader: at once where the call came first (the follower
   missed the deadline). Statistics still held when the next request comes (the call lost)
   go then.

Every message is checked against the mission before it is used (`nodes/admission.py`);
malformed ones are counted with their reason and dropped. No message moves a barrier that later
real ones must pass: a request of any frame is served in turn (at most `MAX_PENDING_REQUESTS`
wait; a newer one pushes out the oldest, counted), the peers' statistics are awaited only for
the frame just before the request's, and a new leader (its liveliness token back after it left)
starts the follower afresh. The node keeps running until SIGINT / SIGTERM.

At the end of a mission the leader asks every follower for its report (the queryable
`<swarm>/report/<id>`); the follower answers between requests, once its peers' statistics of its
last frame are in, so the leader's summary counts every BN-stat byte whoever launched the swarm.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from pathlib import Path

from skyseg_edge.adapt import BnStatistics, PeerStatsBank
from skyseg_edge.adapt.gate import BnGate
from skyseg_edge.adapt.star import enter_aggregate
from skyseg_edge.atomic import write_json_atomic
from skyseg_edge.config import STAR, MissionConfig
from skyseg_edge.data import Box
from skyseg_edge.emulation import DeviceClock, FrameTimes, StageTime
from skyseg_edge.nodes import stages
from skyseg_edge.nodes.admission import check_bnaggregate, check_bncall, check_bnstats, check_request
from skyseg_edge.pipeline import FollowerModel, follower_step
from skyseg_edge.protocol import BnAggregate, BnCall, BnStats, DecodeError, PatchRequest, RefinementResult
from skyseg_edge.transport import FOLLOWER, LEADER, LEADER_ID, Delivery, Inbox, LivelinessEvent, Transport
from skyseg_edge.transport.keys import node_name
from skyseg_edge.world import World

log = logging.getLogger(__name__)

POLL_S = 0.05
#: Requests waiting to be served at most: the leader sends one per frame, and stops sending to
#: a follower that misses a deadline, so a real follower has one or two waiting.
MAX_PENDING_REQUESTS = 4
#: How far (device ms) this follower's clock may be ahead of a request's delivery before it is
#: set back to it: a follower is ahead of the leader only by its own work since its last request.
CLOCK_RESET_MS = 30_000.0
#: How often (s) an idle follower asks whether another process took its id over while this one
#: was unreachable (`Transport.displaced_by`).
DISPLACED_CHECK_S = 2.0
#: Report queries waiting at most: the leader asks once per mission.
MAX_REPORT_QUERIES = 4
#: BN-statistic arrivals remembered for the device clock, oldest forgotten first.
_BN_DELIVERIES_KEPT = 256


class FollowerNode:
    """One follower UAV. `run(stop)` serves patch requests until `stop` is set, or until it finds
    that another process took its id over (`displaced`)."""

    def __init__(self, follower_id: int, world: World, model: FollowerModel, transport: Transport,
                 clock: DeviceClock, *, config: MissionConfig, peer_wait_ms: float,
                 max_age_frames: int = 1):
        self.id = follower_id
        self.name = node_name("follower", follower_id)
        self.world = world
        self.model = model
        self.transport = transport
        self.clock = clock
        self.config = config
        self.peer_wait_s = peer_wait_ms / 1000.0
        self.bank = PeerStatsBank(max_age_frames)
        self.inbox = Inbox()
        self.pending: collections.deque[tuple[PatchRequest, Delivery]] = collections.deque()
        #: The leader's report queries (`Transport.serve_report`), answered between requests.
        self.report_queries: queue.Queue = queue.Queue(maxsize=MAX_REPORT_QUERIES)
        self.bn_delivery_ms: dict[tuple[int, int], float] = {}
        self.previous: PatchRequest | None = None
        self.frames_done = 0
        #: Why `run` stopped early: another process took this follower's id over, else None.
        self.displaced: str | None = None
        #: Frames adapted without some peer's statistics of the frame before (peer wait expired).
        self.frames_without_peers = 0
        #: Waiting requests pushed out by newer ones (`MAX_PENDING_REQUESTS`).
        self.requests_superseded = 0
        #: Times the device clock was set back to a request (`CLOCK_RESET_MS`).
        self.clock_resets = 0
        self._leader_left = False
        layout = model.bn.layout if model.bn is not None else None
        self._bn_check = {"bn_fingerprint": layout.fingerprint, "bn_channels": layout.total_channels} if layout else {}
        #: The BN gate (`adapt.gate`, `--bn-gate`), None without it or without BN adaptation.
        self.gate = BnGate.of_adaptation(model.bn) if layout and config.bn_gate else None
        #: (peer, frame) of statistics the gate refused: that peer is not waited for that frame.
        self.bn_refused: dict[tuple[int, int], str] = {}
        #: The star BN topology: the leader gates and aggregates; frames of the aggregates received.
        self.star = config.bn_topology == STAR
        self.bn_aggregated: set[int] = set()
        #: The star: this follower's statistics of its last frame, held for the leader's call,
        #: and the frames called before their statistics were computed.
        self.held: BnStats | None = None
        self.called: set[int] = set()
        #: Held statistics sent when the next request came, uncalled.
        self.bn_uncalled = 0

    # -- message intake ------------------------------------------------------------------

    def _admit(self, message: PatchRequest | BnStats | BnAggregate | BnCall) -> None:
        """The mission's checks of a decoded message (DecodeError if it fails them)."""
        if isinstance(message, PatchRequest):
            check_request(message, self.world, self.config)
        elif isinstance(message, BnCall):
            check_bncall(message, held_frame=self.held and self.held.frame_id,
                         served_frame=self.previous and self.previous.frame_id)
        elif isinstance(message, BnAggregate):
            flown = self.previous if self.previous is not None and self.previous.frame_id == message.frame_id else None
            check_bnaggregate(message, self.config, participants=flown and flown.participants)
        else:
            check_bnstats(message, self.config, own_id=self.id)
            reason = self.gate and self.gate.screen(message.sender_id, message.frame_id, message.means,
                                                   message.variances)
            if reason:
                self.bn_refused[(message.sender_id, message.frame_id)] = reason
                while len(self.bn_refused) > _BN_DELIVERIES_KEPT:
                    del self.bn_refused[next(iter(self.bn_refused))]
                raise DecodeError(f"BN statistics of frame {message.frame_id} from follower {message.sender_id} "
                                  f"refused by the BN gate ({reason})", reason=reason)

    def _on_liveliness(self, event: LivelinessEvent) -> None:
        if event.role == FOLLOWER and event.joined:
            self.transport.prepare_publishers([event.node_id])
        elif event.role == LEADER and not event.joined:
            self._leader_left = True
        elif event.role == LEADER and self._leader_left:
            self._leader_left = False
            self.pending.clear()
            self.bank.clear()
            self.bn_delivery_ms.clear()
            self.bn_refused.clear()
            self.bn_aggregated.clear()
            self.held = None
            self.called.clear()
            if self.gate:
                self.gate.clear()
            self.previous = None
            log.warning("the leader is back: a new mission, earlier frames and statistics forgotten")

    def _take(self, item) -> None:
        """Sort one inbox item: BN statistics into the bank, requests into the pending queue."""
        if isinstance(item, LivelinessEvent):
            self._on_liveliness(item)
            return
        delivery = self.transport.decode(item, num_classes=self.model.num_classes, admit=self._admit,
                                         **self._bn_check)
        if delivery is None:
            return
        message = delivery.message
        if isinstance(message, BnStats):
            self._delivered(message.sender_id, message.frame_id, delivery)
            self.bank.put(message.sender_id, message.frame_id, BnStatistics.from_message(message))
        elif isinstance(message, BnAggregate):
            for contributor in message.contributors:
                self._delivered(contributor, message.frame_id, delivery)
            enter_aggregate(self.bank, message.frame_id, message.contributors, BnStatistics(
                message.means, message.variances, message.layout_fingerprint))
            self.bn_aggregated.add(message.frame_id)
            while len(self.bn_aggregated) > _BN_DELIVERIES_KEPT:
                self.bn_aggregated.remove(min(self.bn_aggregated))
        elif isinstance(message, BnCall):
            if self.held is not None and self.held.frame_id == message.frame_id:
                self.clock.receive(delivery.delivery_device_ms)
                self._send_held()
            else:  # a frame still to compute: its statistics go as soon as they are
                self.called.add(message.frame_id)
                while len(self.called) > _BN_DELIVERIES_KEPT:
                    self.called.remove(min(self.called))
        elif isinstance(message, PatchRequest):
            if len(self.pending) == MAX_PENDING_REQUESTS:
                dropped, _ = self.pending.popleft()
                self.requests_superseded += 1
                log.warning("dropped the waiting request of frame %d: %d newer ones wait",
                            dropped.frame_id, MAX_PENDING_REQUESTS)
            self.pending.append((message, delivery))

    def _send_held(self) -> None:
        """The held statistics (the star) to the leader, now on the device clock."""
        if self.held is not None:
            self.transport.send_bnstats(LEADER_ID, self.held, sent_device_ms=self.clock.now_ms())
            self.held = None

    def _delivered(self, peer: int, frame_id: int, delivery: Delivery) -> None:
        """When (device clock) this follower had `peer`'s statistics of `frame_id` in hand."""
        self.bn_delivery_ms[(peer, frame_id)] = delivery.delivery_device_ms
        while len(self.bn_delivery_ms) > _BN_DELIVERIES_KEPT:
            del self.bn_delivery_ms[next(iter(self.bn_delivery_ms))]

    def _drain(self, timeout_s: float) -> None:
        try:
            self._take(self.inbox.get(timeout=timeout_s))
            while True:
                self._take(self.inbox.get_nowait())
        except queue.Empty:
            pass

    def _await_peer_statistics(self, request: PatchRequest, stop: threading.Event) -> list[int]:
        """Drain the inbox until every other participant of `request` that is still alive has
        shared its statistics of that frame, or `--peer-wait-ms` passed; the peers still missing.
        A peer whose statistics of that frame the BN gate refused has shared them: not waited for.
        In the star the leader's aggregate of that frame answers for every peer (those it left
        out were refused or silent at the leader)."""
        frame = request.frame_id
        peers = [p for p in request.participants if p != self.id]
        deadline = time.monotonic() + self.peer_wait_s

        def heard(peer: int) -> bool:
            return self.bank.has(peer, frame) or (peer, frame) in self.bn_refused or frame in self.bn_aggregated

        while not stop.is_set() and time.monotonic() < deadline:
            alive = self.transport.alive_followers()
            if all(heard(peer) or peer not in alive for peer in peers):
                break
            self._drain(POLL_S)
        return [peer for peer in peers if not heard(peer)]

    def _wait_for_peers(self, request: PatchRequest, stop: threading.Event) -> None:
        """Hold until the peers of the previous frame have shared its statistics (or time out),
        if the previous request was of the frame just before this one: only those are used. A
        peer whose liveliness token is gone is not waited for."""
        if self.previous is None or self.model.bn is None or self.previous.frame_id != request.frame_id - 1:
            return
        frame = self.previous.frame_id
        peers = [p for p in self.previous.participants if p != self.id]
        missing = self._await_peer_statistics(self.previous, stop)
        if missing:
            self.frames_without_peers += 1
            log.warning("frame %d: no BN statistics of frame %d from followers %s; adapting without them",
                        self.previous.frame_id + 1, frame, missing)
        delivered = [self.bn_delivery_ms[(peer, frame)] for peer in peers if (peer, frame) in self.bn_delivery_ms]
        if delivered:
            self.clock.receive(max(delivered))

    def _answer_report_queries(self, stop: threading.Event) -> None:
        """Answer the leader's report queries, each once this follower's counters hold the whole
        of its last frame: every waiting request served (the caller's condition), and its peers'
        statistics of that frame in (or `--peer-wait-ms` passed)."""
        while not stop.is_set():
            try:
                query = self.report_queries.get_nowait()
            except queue.Empty:
                return
            if self.previous is not None and self.model.bn is not None:
                self._await_peer_statistics(self.previous, stop)
            self.transport.answer_report(query, self.report())

    # -- one frame -----------------------------------------------------------------------

    def _serve(self, request: PatchRequest, delivery: Delivery) -> None:
        times = FrameTimes()
        if self.clock.now_ms() - delivery.delivery_device_ms > CLOCK_RESET_MS:
            # A follower's clock follows the leader's requests, so it is never far ahead of one:
            # a stamp (forged or wrong) pushed it there. Back in step, or every result is late.
            back_ms = self.clock.rewind(delivery.delivery_device_ms)
            self.clock_resets += 1
            log.warning("device clock %.0f ms ahead of the leader's request of frame %d: set back",
                        back_ms, request.frame_id)
        self.clock.receive(delivery.delivery_device_ms)
        times.add(stages.REQUEST_TRANSIT, StageTime(delivery.wall_transit_ms, delivery.device_transit_ms))

        index = request.scene_index
        geo = self.world.scene(index).geo
        box = Box.from_gps(request.box_gps, geo)
        with self.clock.stage(stages.FOLLOWER_CAPTURE, times, device_ms=stages.CAPTURE_DEVICE_MS):
            image = self.world.follower_image(index, box)
        peers = [stats for _, stats in self.bank.for_frame(request.frame_id)]
        output = follower_step(self.model, image, peers=peers)
        # The post-processing is inside the forward pass on the device: paced before it (see the leader).
        postprocess = self.clock.advance(output.timings_ms["follower_postprocess_ms"],
                                         device_ms=stages.INCLUDED_IN_INFERENCE_MS)
        times.add(stages.FOLLOWER_INFERENCE, self.clock.compute(self.model.checkpoint.model_name, image.shape[:2],
                                                                output.timings_ms["follower_inference_ms"]))
        times.add(stages.FOLLOWER_POSTPROCESS, postprocess)
        timings = {}
        for stage, stage_time in times.stages.items():
            timings[f"{stage}_wall_ms"] = stage_time.wall_ms
            timings[f"{stage}_device_ms"] = stage_time.device_ms
        result = RefinementResult(frame_id=request.frame_id, follower_id=self.id, patch=request.patch,
                                  labels=output.labels, probabilities=output.probabilities, timings_ms=timings)
        self.transport.send_result(result, sent_device_ms=self.clock.now_ms())
        peers = [peer for peer in request.participants if peer != self.id]
        if output.statistics is not None and peers:
            stats = output.statistics.to_message(request.frame_id, self.id)
            if self.star:  # sent when the leader calls (or now, if it called already)
                self.held = stats
                if request.frame_id in self.called:
                    self.called.discard(request.frame_id)
                    self._send_held()
            else:
                for to_id in peers:
                    self.transport.send_bnstats(to_id, stats, sent_device_ms=self.clock.now_ms())
        self.previous = request
        self.frames_done += 1

    def run(self, stop: threading.Event) -> None:
        self.transport.subscribe_patch_requests(self.inbox)
        if self.star:  # peers' statistics come through the leader only, and go when it calls
            self.transport.subscribe_bnaggregates(self.inbox)
            self.transport.subscribe_bncalls(self.inbox)
        else:
            self.transport.subscribe_bnstats(self.inbox)
        self.transport.subscribe_liveliness(self.inbox)
        self.transport.serve_report(self.report_queries)
        self.transport.prepare_publishers([])
        self.transport.announce()
        log.info("%s ready (swarm %s)", self.name, self.config.swarm)
        next_check = time.monotonic() + DISPLACED_CHECK_S
        while not stop.is_set():
            if not self.pending:
                self._answer_report_queries(stop)
                self._drain(POLL_S)
                if time.monotonic() >= next_check:
                    next_check = time.monotonic() + DISPLACED_CHECK_S
                    self.displaced = self.transport.displaced_by()
                    if self.displaced is not None:
                        return
                continue
            request, delivery = self.pending.popleft()
            if self.held is not None:
                self.bn_uncalled += 1
                log.info("no call for the BN statistics of frame %d before the request of frame %d: sent now",
                         self.held.frame_id, request.frame_id)
                self._send_held()
            self._wait_for_peers(request, stop)
            if stop.is_set():
                break
            self._serve(request, delivery)

    def report(self) -> dict:
        """What this follower did, for the mission summary: the answer to the leader's report
        query and the `--report` file."""
        return {
            "node": self.name,
            "frames": self.frames_done,
            "frames_without_peers": self.frames_without_peers,
            "requests_superseded": self.requests_superseded,
            "bn_uncalled": self.bn_uncalled,
            "clock_resets": self.clock_resets,
            "device_clock_ms": self.clock.now_ms(),
            **self.transport.counters.snapshot(),
        }

    def write_report(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, self.report(), indent=1)

