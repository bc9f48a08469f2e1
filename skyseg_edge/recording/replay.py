"""Replaying a recording: its wire messages put back on Zenoh (`skyseg-edge replay`).

What is replayed: the messages the recording node received (default; `sent`: what it sent),
each on its key, byte for byte, by a `ReplaySession` that holds the liveliness tokens of the
nodes that sent them. At which pace:

- `recorded`: each message when it was logged, relative to the first;
- `fast`: one after the other, as fast as Zenoh takes them;
- `answer`: each recorded result when the live leader asks for it (a patch request of its frame
  to its follower), everything else as in `fast`. A leader takes a result of a frame only while
  it flies that frame, so this is the pace that re-runs a leader against recorded results: with
  the mission's options, the leader asks for the same cells and fuses the same bytes, and its
  fused maps are those of the recorded mission bit for bit (`tests/test_recording.py`).

Before the first put the replayer waits (at most `wait_s`) until a subscriber matches the first
key, so a node started just before it misses nothing; in `answer` it runs until the leader it
answered leaves (its mission is over) or every result was sent and `linger_s` passed.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from skyseg_edge.protocol import DecodeError, PatchRequest, RefinementResult, decode
from skyseg_edge.recording.reader import Recording, WireMessage
from skyseg_edge.recording.schemas import RECEIVED
from skyseg_edge.transport import keys
from skyseg_edge.transport.replay import ReplaySession

PACES = ("recorded", "fast", "answer")


class ReplayError(RuntimeError):
    """The replay could not do its work (nobody listened, no leader asked); said in one line."""


@dataclass
class ReplayOutcome:
    """What a replay put: messages per type, and in `answer` the requests it had no result for
    and the recorded results nobody asked for."""

    put: Counter = field(default_factory=Counter)
    unanswered: int = 0
    unrequested: int = 0


def _node(name: str) -> tuple[str, int]:
    if name == keys.LEADER:
        return keys.LEADER, keys.LEADER_ID
    role, _, node_id = name.partition("-")
    return role, int(node_id)


def replay(recording: Recording, session: ReplaySession, *, pace: str, direction: str = RECEIVED,
           stop: threading.Event, wait_s: float = 60.0, linger_s: float = 1.0) -> ReplayOutcome:
    """Put `recording`'s messages of `direction` through `session` at `pace` (module docstring)."""
    if pace not in PACES:
        raise ValueError(f"pace must be one of {PACES}, got {pace!r}")
    messages = list(recording.wire_messages(direction))
    if not messages:
        raise ReplayError(f"{recording.path} holds no {direction} messages")
    outcome = ReplayOutcome()
    results: dict[tuple[int, int], WireMessage] = {}
    if pace == "answer":
        for message in messages:
            if message.msg_type == RefinementResult.MSG_TYPE:
                try:
                    envelope = decode(message.payload, expected_type=RefinementResult)
                except DecodeError:
                    continue  # a malformed result the node once received: nothing a leader can ask for
                results[(envelope.message.frame_id, envelope.message.follower_id)] = message
        messages = [m for m in messages if m.msg_type != RefinementResult.MSG_TYPE]
        if not results:
            raise ReplayError(f"{recording.path} holds no {direction} results to answer a leader with")
    requests: queue.SimpleQueue = queue.SimpleQueue()
    leader_seen, leader_left = threading.Event(), threading.Event()

    def liveliness(role: str, node_id: int, joined: bool) -> None:
        if role == keys.LEADER and joined:
            leader_seen.set()
        elif role == keys.LEADER and leader_seen.is_set():
            leader_left.set()

    if pace == "answer":
        session.on_patch_requests(lambda key, payload: requests.put(payload))
        session.on_liveliness(liveliness)
    senders = {_node(m.sender) for m in [*messages, *results.values()]}
    for role, node_id in sorted(senders):
        session.stand_in_for(role, node_id)
    for message in [*messages, *results.values()]:
        session.prepare(message.key)

    if messages:
        if not session.wait_for_subscriber(messages[0].key, wait_s) and not stop.is_set():
            raise ReplayError(f"nobody subscribed to {messages[0].key} within {wait_s:g} s")
        first_ns, started = messages[0].log_time_ns, time.monotonic()
        for message in messages:
            if stop.is_set():
                return outcome
            if pace == "recorded":
                stop.wait(max(0.0, started + (message.log_time_ns - first_ns) / 1e9 - time.monotonic()))
            session.put(message.key, message.payload)
            outcome.put[message.msg_type] += 1
    if pace != "answer":
        stop.wait(linger_s)  # the last puts leave before the session closes its links
        return outcome

    answered: set[tuple[int, int]] = set()
    deadline = time.monotonic() + wait_s
    while not stop.is_set() and not leader_left.is_set():
        if len(answered) == len(results):
            stop.wait(linger_s)
            break
        if not leader_seen.is_set() and time.monotonic() > deadline:
            raise ReplayError(f"no leader of swarm {session.swarm!r} came within {wait_s:g} s")
        try:
            payload = requests.get(timeout=0.05)
        except queue.Empty:
            continue
        try:
            envelope = decode(payload, expected_type=PatchRequest)
        except DecodeError:
            continue
        wanted = (envelope.message.frame_id, envelope.message.follower_id)
        message = results.get(wanted)
        if message is None:
            outcome.unanswered += 1
            continue
        session.put(message.key, message.payload)
        answered.add(wanted)
        outcome.put[message.msg_type] += 1
    outcome.unrequested = len(results) - len(answered)
    return outcome
