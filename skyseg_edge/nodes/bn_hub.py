"""The leader's end of the star BN topology (`--bn-topology star`, `adapt/star.py`).

Each participant of frame t sends its BN statistics of frame t once, to the leader
(`<swarm>/bnstats/0/<id>`), when the leader calls for them (`call`, `<swarm>/bncall/<id>`,
`protocol.BnCall`): the leader calls once the frame's results are in or its deadline passed, so
that on the leader's radio no participant's statistics queue before another's result of the
same frame (results first; over one shared 24 Mbit/s channel three 71,488 B uploads are 72 ms).
The hub, a thread of the leader, checks each against the mission (a participant of a frame
whose statistics it still gathers: `frame_id`, `sender_id`), screens it with the BN gate
(`adapt/gate.py`, `--bn-gate`: refused statistics are counted under
`rejected.bnstats.<reason>` and left out of every aggregate), and once every participant still
alive has been heard, or `wait_s` after the call, sends each participant the mean of the other
participants' admitted statistics (`<swarm>/bnaggregate/<id>`, `protocol.BnAggregate`). A
participant whose peers were all refused or silent gets nothing and adapts alone after its peer
wait.

On the device clock an aggregate leaves when the last statistics it waited for reached the
leader (the mean itself is a few thousand additions).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass, field

from skyseg_edge.adapt import BnStatistics
from skyseg_edge.adapt.gate import BnGate
from skyseg_edge.adapt.star import mean_of_others
from skyseg_edge.config import STAR, MissionConfig
from skyseg_edge.nodes.admission import check_bnstats
from skyseg_edge.nodes.runtime import load_weights
from skyseg_edge.pipeline import FollowerModel
from skyseg_edge.protocol import BnAggregate, BnCall, BnStats, DecodeError
from skyseg_edge.transport import Inbox, Transport
from skyseg_edge.transport.keys import LEADER_ID

log = logging.getLogger(__name__)

POLL_S = 0.02
#: Frames whose statistics the hub gathers at once; an older one is aggregated as it stands
#: (a leader pipelines at most two frames).
MAX_OPEN_FRAMES = 4


@dataclass
class _Gathering:
    """One frame's statistics as they come in."""

    participants: tuple[int, ...]
    #: `time.monotonic()` of the call for its statistics (None until the leader calls).
    called_s: float | None = None
    admitted: dict[int, BnStatistics] = field(default_factory=dict)
    refused: set[int] = field(default_factory=set)
    #: The latest device-clock delivery of a statistic heard for this frame.
    last_delivery_ms: float = 0.0

    def heard(self, follower_id: int) -> bool:
        return follower_id in self.admitted or follower_id in self.refused


class BnHub:
    """Gathers the participants' statistics per frame and returns each participant the mean of
    the others' (module docstring). `expect` a frame before its requests go out, `call` it once
    its results are in; `start` before the first frame, `close` after the last."""

    def __init__(self, transport: Transport, config: MissionConfig, *, bn_fingerprint: str, bn_channels: int,
                 gate: BnGate | None, wait_s: float):
        self.transport = transport
        self.config = config
        self.bn_check = {"bn_fingerprint": bn_fingerprint, "bn_channels": bn_channels}
        self.gate = gate
        self.wait_s = wait_s
        self.inbox = Inbox()
        self.aggregates_sent = 0
        self._open: dict[int, _Gathering] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bn-hub", daemon=True)

    @classmethod
    def of_mission(cls, transport: Transport, config: MissionConfig, *, wait_s: float) -> BnHub | None:
        """The leader's hub in the star BN topology, if the followers share BN statistics (the
        follower checkpoint gives the layout and the gate's source statistics); else None."""
        if config.bn_topology != STAR or not config.adapt:
            return None
        follower = FollowerModel(load_weights(config.follower_weights, "follower", config.dataset), adapt=True)
        if follower.bn is None:
            return None
        return cls(transport, config, bn_fingerprint=follower.bn.layout.fingerprint,
                   bn_channels=follower.bn.layout.total_channels,
                   gate=BnGate.of_adaptation(follower.bn) if config.bn_gate else None, wait_s=wait_s)

    def start(self) -> None:
        self.transport.subscribe_bnstats(self.inbox)
        self._thread.start()

    def expect(self, frame_id: int, participants: tuple[int, ...]) -> None:
        """Frame `frame_id`'s participants will send their statistics (two or more: a lone
        participant has no peers to share with)."""
        if len(participants) < 2:
            return
        with self._lock:
            self._open[frame_id] = _Gathering(tuple(sorted(participants)))
            for old in sorted(self._open)[:-MAX_OPEN_FRAMES]:
                self._send(old, self._open.pop(old))

    def call(self, frame_id: int, *, sent_device_ms: float) -> None:
        """Call frame `frame_id`'s participants for their statistics, at device time
        `sent_device_ms` (its results are in, or its deadline passed); nothing for a frame not
        expected (a lone participant's)."""
        with self._lock:
            gathering = self._open.get(frame_id)
            if gathering is None or gathering.called_s is not None:
                return
            gathering.called_s = time.monotonic()
            participants = gathering.participants
        for follower_id in participants:
            self.transport.send_bncall(BnCall(frame_id=frame_id, follower_id=follower_id),
                                       sent_device_ms=sent_device_ms)

    def close(self) -> None:
        """Send what the open frames have, and stop the thread."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        with self._lock:
            for frame_id in sorted(self._open):
                self._send(frame_id, self._open[frame_id])
            self._open.clear()

    # -- the thread ----------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                item = self.inbox.get(timeout=POLL_S)
            except queue.Empty:
                item = None
            if item is not None:
                self._take(item)
            self._send_ready()

    def _take(self, item) -> None:
        delivery = self.transport.decode(item, admit=self._admit, **self.bn_check)  # entered, or counted
        if delivery is None:
            return
        with self._lock:
            gathering = self._open.get(delivery.message.frame_id)
            if gathering is not None:
                gathering.last_delivery_ms = max(gathering.last_delivery_ms, delivery.delivery_device_ms)

    def _admit(self, stats: BnStats) -> None:
        """A contribution checked against the mission and the gate, then entered (DecodeError
        if refused: the Transport counts it)."""
        check_bnstats(stats, self.config, own_id=LEADER_ID)
        with self._lock:
            gathering = self._open.get(stats.frame_id)
            if gathering is None:
                raise DecodeError(f"BN statistics of frame {stats.frame_id}, whose statistics the leader "
                                  "does not gather (not flown, or already aggregated)", reason="frame_id")
            if stats.sender_id not in gathering.participants:
                raise DecodeError(f"follower {stats.sender_id} did not fly frame {stats.frame_id}",
                                  reason="sender_id")
            reason = self.gate and self.gate.screen(stats.sender_id, stats.frame_id, stats.means, stats.variances)
            if reason:
                gathering.refused.add(stats.sender_id)
                raise DecodeError(f"BN statistics of frame {stats.frame_id} from follower {stats.sender_id} "
                                  f"refused by the BN gate ({reason})", reason=reason)
            gathering.admitted[stats.sender_id] = BnStatistics.from_message(stats)

    def _send_ready(self) -> None:
        now = time.monotonic()
        alive = self.transport.alive_followers()
        with self._lock:
            for frame_id, gathering in sorted(self._open.items()):
                waiting = [p for p in gathering.participants if not gathering.heard(p) and p in alive]
                waited_out = gathering.called_s is not None and now - gathering.called_s >= self.wait_s
                if not waiting or waited_out:
                    if waiting:
                        log.warning("frame %d: no BN statistics from followers %s within %.1f s; aggregating "
                                    "without them", frame_id, waiting, self.wait_s)
                    self._send(frame_id, self._open.pop(frame_id))

    def _send(self, frame_id: int, gathering: _Gathering) -> None:
        for receiver in gathering.participants:
            aggregate = mean_of_others(gathering.admitted, receiver)
            if aggregate is None:
                continue
            contributors, statistics = aggregate
            message = BnAggregate(frame_id=frame_id, follower_id=receiver, contributors=contributors,
                                  layout_fingerprint=statistics.fingerprint, means=statistics.means,
                                  variances=statistics.variances)
            self.transport.send_bnaggregate(message, sent_device_ms=gathering.last_delivery_ms)
            self.aggregates_sent += 1
