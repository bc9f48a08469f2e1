"""`Transport`: one node's Zenoh session, the only place in the project that opens one.

A node opens a Transport, subscribes to its keys (samples go to the node's own queue),
announces itself with a liveliness token, sends messages, decodes what it takes from its queue,
and closes the Transport on exit:

    inbox = queue.Queue()
    with stop_on_signals() as stop, Transport(settings, swarm="skyseg", role="follower", node_id=2) as t:
        t.subscribe_patch_requests(inbox)
        t.subscribe_liveliness(inbox)
        t.announce()
        while not stop.is_set():
            item = inbox.get(timeout=0.1)          # (queue.Empty handling left out)
            if isinstance(item, LivelinessEvent): ...
            elif (delivery := t.decode(item, max_hw=...)) is not None: ...   # delivery.message
            t.send_result(result, sent_device_ms=...)

The emulated radio (`radio=`) is applied here on both sides, so the nodes never see it: every
outgoing message is scheduled on this node's radio in `_send` and stamped with the device time
its transmission starts; every message `decode` accepts is scheduled on the receiving side in the
order the node takes it, and comes back as a `Delivery` with its device-clock delivery time.

In real time (`realtime=True`, the nodes' `--pace realtime`) the radio exists on the wall clock
too: the wall stamp of an outgoing message is when its transmission starts (now plus its wait for
this node's radio), and `decode` holds each message until that stamp plus its modelled transit
(at most `MAX_HOLD_MS` past its arrival), so a node has it in hand when the radio would have
delivered it. (On links the kernel shapes, netns or containers, the nodes fly `--link ideal`: a
modelled transit of zero, nothing held twice.)
"""

from __future__ import annotations

import functools
import json
import logging
import os
import queue
import threading
import time
from collections.abc import Callable, Iterable, Mapping

import zenoh

from skyseg_edge.emulation.radio import Radio
from skyseg_edge.protocol import (
    DEFAULT_MAX_HW,
    PAPER_WIRE,
    WIRES,
    BnAggregate,
    BnCall,
    BnStats,
    DecodeError,
    Envelope,
    Message,
    PatchRequest,
    RefinementResult,
    decode,
    encode,
    encoded_size,
    wire_form,
)
from skyseg_edge.transport import keys
from skyseg_edge.transport.claim import IdClaim
from skyseg_edge.transport.config import ZenohSettings
from skyseg_edge.transport.counters import RECEIVED, SENT
from skyseg_edge.transport.inbox import Delivery, Received
from skyseg_edge.transport.link_loss import CountersWithLinkLoss
from skyseg_edge.transport.liveliness import AliveNodes
from skyseg_edge.transport.membership import NONCE_BYTES
from skyseg_edge.transport.reports import ReportQueries
from skyseg_edge.transport.zenoh_log import ZenohLogTap

log = logging.getLogger(__name__)

#: Message class carried on each data key kind.
_MESSAGE_CLASS_OF_KIND: dict[str, type[Message]] = {
    keys.PATCH: PatchRequest,
    keys.RESULT: RefinementResult,
    keys.BNSTATS: BnStats,
    keys.BNAGGREGATE: BnAggregate,
    keys.BNCALL: BnCall,
}
#: Key kinds whose payloads are large (multi-fragment): they must never be dropped under load.
_LARGE_KINDS = frozenset({keys.RESULT, keys.BNSTATS, keys.BNAGGREGATE})
#: Largest payload accepted on a key kind unless the node sets its mission's own bound: a
#: request is a few hundred bytes; results and BN statistics are bounded by the codec's limits.
DEFAULT_MAX_PAYLOAD_BYTES = {keys.PATCH: 64 * 1024, keys.BNCALL: 64 * 1024}
#: In real time, the longest a message is held past its arrival (its transit and its sender's
#: queueing are far shorter on every profile): a wrong wall stamp can stall a node no longer.
MAX_HOLD_MS = 10_000.0


def _open_session(settings: ZenohSettings, config: zenoh.Config | None = None) -> zenoh.Session:
    """A Zenoh session for `settings` (`config`: its `to_zenoh_config()`, if the caller has it),
    with Zenoh's own log on stderr as RUST_LOG asks (none without it) and a warning for each
    setting of the config file the project overrides; raises ConnectionError if Zenoh refuses it."""
    zenoh.try_init_log_from_env()
    config = config if config is not None else settings.to_zenoh_config()
    for overridden in settings.overridden_file_settings():
        log.warning(overridden)
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        raise ConnectionError(
            f"cannot open a Zenoh session (listen {config.get_json('listen/endpoints')}, "
            f"connect {config.get_json('connect/endpoints')}): {error}"
        ) from None


def _declare_publisher(session: zenoh.Session, key: str, *, large: bool) -> zenoh.Publisher:
    """Large payloads BLOCK (DROP loses multi-fragment messages under load); small control
    messages DROP and go express (unbatched), so they never wait behind a large one."""
    if large:
        return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP, express=True)


def _check_addressing(parsed: keys.ParsedKey, envelope: Envelope) -> None:
    """The key a payload came on must agree with its header and message: the swarm, the
    follower the key names, and the sender (the leader on a patch, BN-aggregate or BN-call key,
    the key's follower on a result or BN-stat key)."""
    message = envelope.message
    if envelope.swarm != parsed.swarm:
        raise DecodeError(f"swarm {envelope.swarm!r} in the header, {parsed.swarm!r} in the key")
    sender = keys.node_name(keys.LEADER if parsed.kind in keys.FROM_LEADER else keys.FOLLOWER, parsed.sender_id)
    if envelope.sender != sender:
        raise DecodeError(f"sender {envelope.sender!r} in the header of a message on {sender}'s key", reason="sender")
    if isinstance(message, BnStats):
        if parsed.ids[1] != message.sender_id:
            raise DecodeError(f"BN stats of follower {message.sender_id} on key from {parsed.ids[1]}")
    elif parsed.ids[0] != message.follower_id:
        raise DecodeError(f"message for follower {message.follower_id} on key for {parsed.ids[0]}")


class Transport(IdClaim, ReportQueries):
    """One node's session: typed sends, subscriptions into a queue, liveliness, byte counters.

    `role` is `leader` or `follower`, `node_id` the follower id (0 for the leader), and
    `node_name` the sender name in headers and link counters (default `leader` /
    `follower-<id>`). With a `radio` (the emulated link model), every message is scheduled on
    this node's radio before it goes out and stamped with the device time its transmission
    starts, and every message it decodes is delivered through the same radio (module
    docstring), on the wall clock too with `realtime`. With `followers` = N, only followers
    1..N are members: their liveliness tokens count, and a result or BN-stat sample on a key of
    another id is rejected (`not_member`) before its payload is copied, as is one larger than
    its kind's limit (`limit_payloads`; `too_large`). Results are sent in `result_wire`
    (`protocol.WIRES`, the mission's `--wire`) and a result received in another is refused
    (`result_wire`). With a `tap` (a recorder's `wire`), every
    payload put and every sample taken into the node's queue is also handed, as it is, to
    `tap(direction, key, payload, wall_ns)` (direction `sent` / `received`), which must not block.
    Thread-safe; close it (or use it as a context manager).
    """

    def __init__(
        self,
        settings: ZenohSettings,
        *,
        swarm: str,
        role: str,
        node_id: int,
        node_name: str | None = None,
        radio: Radio | None = None,
        followers: int | None = None,
        realtime: bool = False,
        tap: Callable[[str, str, bytes, int], None] | None = None,
        result_wire: str = PAPER_WIRE,
    ) -> None:
        if result_wire not in WIRES:
            raise ValueError(f"unknown result wire {result_wire!r}; valid: {', '.join(WIRES)}")
        self._alive_key = keys.alive_key(swarm, role, node_id)  # validates all three
        self.swarm = swarm
        self.role = role
        self.node_id = node_id
        self.node_name = node_name or keys.node_name(role, node_id)
        self.counters = CountersWithLinkLoss()
        self.radio = radio
        self.realtime = realtime
        self.tap = tap
        self.result_wire = result_wire
        self.members = None if followers is None else frozenset(range(1, followers + 1))
        self.max_payload_bytes = dict(DEFAULT_MAX_PAYLOAD_BYTES)
        self._alive = AliveNodes((role, node_id), self.counters, self.members)
        self._lock = threading.Lock()
        #: The radio model is one timeline: a node's threads (the leader's BN hub) take turns on it.
        self._radio_lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[zenoh.Subscriber] = []
        self._token: zenoh.LivelinessToken | None = None
        self._nonce = os.urandom(NONCE_BYTES)
        self._announced_wall_ns: int | None = None
        self._closed = False
        config = settings.to_zenoh_config()
        self._lease_s = json.loads(config.get_json("transport/link/tx/lease")) / 1000
        self._queryables: list[zenoh.Queryable] = []
        #: Mutual TLS on every link (and, with it, the access list of `--secure`).
        self.secure = settings.tls is not None
        if self.secure:  # what Zenoh refuses before this node sees it, counted from its log
            self.counters.zenoh_refusals = ZenohLogTap.install().refusals
        else:
            ZenohLogTap.leave_out()
        self._session = _open_session(settings, config)
        try:
            self._subscribers.append(
                self._session.liveliness().declare_subscriber(
                    keys.all_alive(self.swarm), self._on_liveliness, history=True
                )
            )
            if role == keys.LEADER:
                self._queryables.append(
                    self._session.declare_queryable(keys.members_key(self.swarm), self._on_members_query)
                )
        except BaseException:
            self._session.close()
            raise

    # -- lifecycle -----------------------------------------------------------------------

    def radio_busy(self, since_ms: float, until_ms: float) -> dict:
        """The radio's busy fractions between two device times (`Radio.busy`); {} without one."""
        if self.radio is None:
            return {}
        with self._radio_lock:
            return self.radio.busy(since_ms, until_ms)

    def limit_payloads(self, max_payload_bytes: Mapping[str, int]) -> None:
        """Refuse payloads larger than these per key kind from now on (`too_large`)."""
        self.max_payload_bytes = {**self.max_payload_bytes, **max_payload_bytes}

    def announce(self) -> None:
        """Declare this node's liveliness token. Call it after subscribing, so a peer that sees
        the node alive also finds its subscriptions. Idempotent."""
        with self._lock:
            self._check_open()
            if self._token is None:
                self._announced_wall_ns = time.time_ns()
                self._queryables.append(self._session.declare_queryable(
                    keys.holder_key(self.swarm, self.role, self.node_id), self._on_holder_query))
                self._token = self._session.liveliness().declare_token(self._alive_key)

    def prepare_publishers(self, follower_ids: Iterable[int]) -> None:
        """Declare now the publishers this node will use towards these followers: the leader's
        patch-request, BN-aggregate and BN-call keys; a follower's own result key and its BN-stat keys to
        the others and to the leader (the star topology's).

        Through a router, a peer learns where the subscribers of a key are only after it has
        declared a publisher for it; until the router answers, puts also go to the router,
        which drops them. Declaring ahead (when a follower joins) keeps the first message of
        each link from crossing the network twice.
        """
        if self.role == keys.LEADER:
            wanted = [keys.patch_key(self.swarm, i) for i in follower_ids]
            wanted += [keys.bnaggregate_key(self.swarm, i) for i in follower_ids]
            wanted += [keys.bncall_key(self.swarm, i) for i in follower_ids]
        else:
            wanted = [keys.result_key(self.swarm, self.node_id), keys.bnstats_key(self.swarm, keys.LEADER_ID, self.node_id)]
            wanted += [keys.bnstats_key(self.swarm, i, self.node_id) for i in follower_ids if i != self.node_id]
        for key in wanted:
            self._publisher(key)

    def close(self) -> None:
        """Close the session (token, subscriptions and publishers go with it). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._session.close()

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- sending -------------------------------------------------------------------------

    def send_patch_request(self, request: PatchRequest, *, sent_device_ms: float = 0.0) -> int:
        """Send `request` to follower `request.follower_id`; returns the payload bytes."""
        key = keys.patch_key(self.swarm, request.follower_id)
        receiver = keys.node_name(keys.FOLLOWER, request.follower_id)
        return self._send(key, request, receiver=receiver, sent_device_ms=sent_device_ms)

    def send_result(self, result: RefinementResult, *, sent_device_ms: float = 0.0) -> int:
        """Send `result` to the leader; returns the payload bytes."""
        key = keys.result_key(self.swarm, result.follower_id)
        return self._send(key, result, receiver=keys.LEADER, sent_device_ms=sent_device_ms)

    def send_bnstats(self, to_id: int, stats: BnStats, *, sent_device_ms: float = 0.0) -> int:
        """Send `stats` to follower `to_id` (one put per peer), or to the leader with `to_id` 0
        (the star topology); returns the payload bytes."""
        key = keys.bnstats_key(self.swarm, to_id, stats.sender_id)
        receiver = keys.LEADER if to_id == keys.LEADER_ID else keys.node_name(keys.FOLLOWER, to_id)
        return self._send(key, stats, receiver=receiver, sent_device_ms=sent_device_ms)

    def send_bnaggregate(self, aggregate: BnAggregate, *, sent_device_ms: float = 0.0) -> int:
        """Send the leader's `aggregate` to follower `aggregate.follower_id`; the payload bytes."""
        key = keys.bnaggregate_key(self.swarm, aggregate.follower_id)
        receiver = keys.node_name(keys.FOLLOWER, aggregate.follower_id)
        return self._send(key, aggregate, receiver=receiver, sent_device_ms=sent_device_ms)

    def send_bncall(self, call: BnCall, *, sent_device_ms: float = 0.0) -> int:
        """Call follower `call.follower_id` for its BN statistics of `call.frame_id`; the payload bytes."""
        key = keys.bncall_key(self.swarm, call.follower_id)
        receiver = keys.node_name(keys.FOLLOWER, call.follower_id)
        return self._send(key, call, receiver=receiver, sent_device_ms=sent_device_ms)

    def wait_for_subscribers(self, key: str, timeout_s: float) -> bool:
        """Wait until some subscriber matches `key` (a key built by `keys`); False on timeout."""
        publisher = self._publisher(key)
        deadline = time.monotonic() + timeout_s
        while not publisher.matching_status.matching:  # an object, not the bool the stub says
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def _send(self, key: str, message: Message, *, receiver: str, sent_device_ms: float) -> int:
        sent_wall_ns = time.time_ns()
        dropped = False
        form = wire_form(message, self.result_wire)  # a compact result is compressed here, once
        if self.radio is not None:
            size = encoded_size(form, swarm=self.swarm, sender=self.node_name)
            with self._radio_lock:
                transfer = self.radio.transmit(receiver, size, sent_device_ms)
            start_ms, dropped = transfer.start_ms, transfer.dropped
            if self.realtime:  # its transmission starts once this node's radio is free
                sent_wall_ns += round((start_ms - sent_device_ms) * 1e6)
            sent_device_ms = start_ms
        payload = encode(form, swarm=self.swarm, sender=self.node_name, sent_device_ms=sent_device_ms,
                         sent_wall_ns=sent_wall_ns)
        if dropped:  # the link lost it whole (--link ...,drop=P): radio time taken, nothing put
            self.counters.record_lost(message.MSG_TYPE, sender=self.node_name, receiver=receiver,
                                      data_bytes=form.data_bytes, payload_bytes=len(payload))
            log.info("the link dropped a %s to %s (frame %d)", message.MSG_TYPE, receiver, message.frame_id)
            return len(payload)
        self._put(key, payload)
        self.counters.record(
            SENT,
            message.MSG_TYPE,
            sender=self.node_name,
            receiver=receiver,
            frame_id=message.frame_id,
            data_bytes=form.data_bytes,
            payload_bytes=len(payload),
        )
        return len(payload)

    def _put(self, key: str, payload: bytes) -> None:
        """Every outgoing payload passes here (and to the tap)."""
        self._publisher(key).put(payload)
        if self.tap is not None:
            self.tap(SENT, key, payload, time.time_ns())

    def _publisher(self, key: str) -> zenoh.Publisher:
        with self._lock:
            self._check_open()
            publisher = self._publishers.get(key)
            if publisher is None:
                large = keys.parse_key(key).kind in _LARGE_KINDS
                publisher = _declare_publisher(self._session, key, large=large)
                self._publishers[key] = publisher
            return publisher

    # -- receiving -----------------------------------------------------------------------

    def subscribe_patch_requests(self, inbox: queue.Queue) -> None:
        """Patch requests addressed to this follower go to `inbox` as `Received`."""
        self._subscribe(keys.patch_key(self.swarm, self.node_id), keys.PATCH, inbox)

    def subscribe_results(self, inbox: queue.Queue) -> None:
        """Results of every follower go to `inbox` as `Received`."""
        self._subscribe(keys.all_results(self.swarm), keys.RESULT, inbox)

    def subscribe_bnaggregates(self, inbox: queue.Queue) -> None:
        """The leader's BN aggregates for this follower (the star topology) go to `inbox`."""
        self._subscribe(keys.bnaggregate_key(self.swarm, self.node_id), keys.BNAGGREGATE, inbox)

    def subscribe_bncalls(self, inbox: queue.Queue) -> None:
        """The leader's calls for this follower's BN statistics (the star topology) go to `inbox`."""
        self._subscribe(keys.bncall_key(self.swarm, self.node_id), keys.BNCALL, inbox)

    def subscribe_bnstats(self, inbox: queue.Queue) -> None:
        """BN stats addressed to this follower go to `inbox` as `Received`."""
        self._subscribe(keys.bnstats_to(self.swarm, self.node_id), keys.BNSTATS, inbox)

    def subscribe_liveliness(self, inbox: queue.Queue) -> None:
        """`LivelinessEvent`s go to `inbox`: `joined` for each node alive now, then changes."""
        self._alive.add_inbox(inbox)

    def alive_followers(self) -> set[int]:
        """Ids of the followers whose liveliness token is present, this node excluded."""
        return self._alive.followers()

    def decode(
        self,
        received: Received,
        *,
        num_classes: int | None = None,
        bn_fingerprint: str | None = None,
        bn_channels: int | None = None,
        max_hw: tuple[int, int] = DEFAULT_MAX_HW,
        admit: Callable[[Message], None] | None = None,
        sent_before_device_ms: float | None = None,
    ) -> Delivery | None:
        """The checked message of `received` (see `protocol.decode` for the checks), counted as
        received and delivered through this node's radio; None, counted as malformed with its
        reason and logged, if it is invalid or `admit(message)` raises `DecodeError` (the node's
        checks against its mission), or its device send stamp is not before
        `sent_before_device_ms` (a stamp no real sender can have yet: scheduled on the radio it
        would hold the link until then)."""
        parsed = keys.parse_key(received.key)
        try:
            envelope = decode(
                received.payload,
                expected_type=_MESSAGE_CLASS_OF_KIND[parsed.kind],
                num_classes=num_classes,
                bn_fingerprint=bn_fingerprint,
                bn_channels=bn_channels,
                max_hw=max_hw,
                wire=self.result_wire,
            )
            _check_addressing(parsed, envelope)
            if admit is not None:
                admit(envelope.message)
            if sent_before_device_ms is not None and envelope.sent_device_ms >= sent_before_device_ms:
                raise DecodeError(f"sent at device time {envelope.sent_device_ms:.0f} ms, not before "
                                  f"{sent_before_device_ms:.0f} ms", reason="sent_device_ms")
        except DecodeError as error:
            self.counters.record_malformed(parsed.kind, error.reason)
            log.warning("dropped a malformed %s on %s (%s): %s", parsed.kind, received.key, error.reason, error)
            return None
        message = envelope.message
        self.counters.record(
            RECEIVED,
            message.MSG_TYPE,
            sender=envelope.sender,
            receiver=self.node_name,
            frame_id=message.frame_id,
            data_bytes=envelope.data_bytes,
            payload_bytes=envelope.payload_bytes,
        )
        delivery_ms = envelope.sent_device_ms
        in_hand_ns = received.received_wall_ns
        if self.radio is not None:
            with self._radio_lock:
                delivery_ms = self.radio.receive(envelope.sender, envelope.payload_bytes,
                                                 envelope.sent_device_ms).delivery_ms
            if self.realtime:
                in_hand_ns = self._hold(envelope, delivery_ms, received.received_wall_ns)
        return Delivery(envelope, in_hand_ns, delivery_ms)

    @staticmethod
    def _hold(envelope: Envelope, delivery_ms: float, received_wall_ns: int) -> int:
        """Sleep until the radio delivers the message on the wall clock (module docstring);
        the wall time it is in hand."""
        transit_ns = round((delivery_ms - envelope.sent_device_ms) * 1e6)
        due_ns = min(envelope.sent_wall_ns + transit_ns, received_wall_ns + round(MAX_HOLD_MS * 1e6))
        wait_ns = due_ns - time.time_ns()
        if wait_ns > 0:
            time.sleep(wait_ns / 1e9)
        return max(received_wall_ns, due_ns)

    def _subscribe(self, key_expr: str, kind: str, inbox: queue.Queue) -> None:
        callback = functools.partial(self._on_sample, kind, inbox)
        with self._lock:
            self._check_open()
            self._subscribers.append(self._session.declare_subscriber(key_expr, callback))

    def _on_sample(self, kind: str, inbox: queue.Queue, sample: zenoh.Sample) -> None:
        """Every incoming data sample passes here, on a Zenoh thread: copy out, never block."""
        received_wall_ns = time.time_ns()
        key = str(sample.key_expr)
        try:
            parsed = keys.parse_key(key)
            if parsed.kind != kind:
                raise ValueError(f"not a {kind} key")
        except ValueError as error:
            self.counters.record_malformed(kind, "key")
            log.warning("dropped a sample on unexpected key %s: %s", key, error)
            return
        sender = parsed.sender_id
        if kind not in keys.FROM_LEADER and self.members is not None and sender not in self.members:
            self.counters.record_malformed(kind, "not_member")
            log.warning("dropped a %s on %s: follower %d is not in the swarm", kind, key, sender)
            return
        size = len(sample.payload)
        if size > self.max_payload_bytes.get(kind, size):
            self.counters.record_malformed(kind, "too_large")
            log.warning("dropped a %s on %s: %d bytes, at most %d expected", kind, key, size,
                        self.max_payload_bytes[kind])
            return
        payload = sample.payload.to_bytes()
        try:
            inbox.put_nowait(Received(key, payload, received_wall_ns))
        except queue.Full:
            self.counters.record_dropped(kind)
            log.warning("dropped a %s on %s: the node's queue is full", kind, key)
            return
        if self.tap is not None:
            self.tap(RECEIVED, key, payload, received_wall_ns)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        self._alive.update(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"the transport of {self.node_name} is closed")
