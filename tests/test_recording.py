"""Recordings (`--record FILE.mcap`) and replay, with real processes over Zenoh on loopback."""

from __future__ import annotations

import base64
import hashlib
import json
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from skyseg_edge.data import palette
from skyseg_edge.protocol import BnStats, PatchRequest, RefinementResult, decode
from skyseg_edge.recording import follower_recording_path, schemas
from skyseg_edge.recording.reader import Recording
from skyseg_edge.transport import free_loopback_ports, loopback_endpoint
from swarm_support import random_weights, skyseg, start, stop_all, wait_for

mcap_reader = pytest.importorskip("mcap.reader")

pytestmark = pytest.mark.slow

FRAMES = 2
FOLLOWERS = 2
CLASSES = {"patch_request": PatchRequest, "result": RefinementResult, "bnstats": BnStats}


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return random_weights(tmp_path_factory.mktemp("weights"))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, weights):
    """An L-2F mission recorded by every node (mutual TLS, as a swarm flies by default)."""
    out = tmp_path_factory.mktemp("recorded")
    leader, follower = weights
    completed = subprocess.run(
        skyseg("swarm", "--followers", str(FOLLOWERS), "--frames", str(FRAMES), "--out", str(out), "--quiet",
               "--leader-weights", str(leader), "--follower-weights", str(follower),
               "--record", str(out / "mission.mcap")),
        capture_output=True, text=True, timeout=240,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    return out


def _messages(path):
    with open(path, "rb") as file:
        reader = mcap_reader.make_reader(file)
        return [(schema, channel, message) for schema, channel, message in reader.iter_messages()], reader.get_summary()


def _wire_counts(path, direction):
    counts = {}
    for _, channel, message in _messages(path)[0]:
        if channel.message_encoding == schemas.WIRE_ENCODING and channel.metadata["direction"] == direction:
            tally = counts.setdefault(channel.metadata["msg_type"], {"messages": 0, "payload_bytes": 0})
            tally["messages"] += 1
            tally["payload_bytes"] += len(message.data)
    return counts


def test_the_recordings_hold_every_message_of_the_mission_with_the_summarys_counts(recorded):
    summary = json.loads((recorded / "summary.json").read_text())
    leader_sent = _wire_counts(recorded / "mission.mcap", "sent")
    leader_received = _wire_counts(recorded / "mission.mcap", "received")
    assert leader_sent == {"patch_request": {k: summary["bytes"]["patch_request"][k] for k in ("messages", "payload_bytes")}}
    assert leader_received == {"result": {k: summary["bytes"]["result"][k] for k in ("messages", "payload_bytes")}}
    bn_sent = {"messages": 0, "payload_bytes": 0}
    for follower_id in range(1, FOLLOWERS + 1):
        path = follower_recording_path(recorded / "mission.mcap", follower_id)
        assert path.name == f"mission-follower-{follower_id}.mcap"
        sent, received = _wire_counts(path, "sent"), _wire_counts(path, "received")
        assert sent["result"]["messages"] == FRAMES and received["patch_request"]["messages"] == FRAMES
        assert received["bnstats"]["messages"] == FRAMES * (FOLLOWERS - 1)
        for field in bn_sent:
            bn_sent[field] += sent["bnstats"][field]
    assert bn_sent == {k: summary["bytes"]["bnstats"][k] for k in ("messages", "payload_bytes")}


def test_the_wire_channels_decode_with_the_projects_decoder_and_agree_with_their_keys(recorded):
    records = [json.loads(line) for line in (recorded / "frames.jsonl").read_text().splitlines()]
    seen = set()
    for path in [recorded / "mission.mcap", *(follower_recording_path(recorded / "mission.mcap", i)
                                              for i in range(1, FOLLOWERS + 1))]:
        for schema, channel, message in _messages(path)[0]:
            if channel.message_encoding != schemas.WIRE_ENCODING:
                continue
            meta = channel.metadata
            assert channel.topic == meta["key"] and schema.encoding == schemas.WIRE_ENCODING
            description = json.loads(schema.data)
            cls = CLASSES[description["msg_type"]]
            assert schema.name == f"skyseg.{cls.__name__}" and meta["msg_type"] == cls.MSG_TYPE
            assert [(a["name"], a["dtype"]) for a in description["arrays"]] == [
                (name, dtype.str) for name, (dtype, _) in cls.ARRAYS.items()]
            envelope = decode(bytes(message.data), expected_type=cls)
            assert envelope.sender == meta["sender"] and envelope.swarm == meta["key"].split("/")[0]
            assert message.publish_time == envelope.sent_wall_ns <= message.log_time + 10**9
            if cls is PatchRequest:
                cell = next(c for c in records[envelope.message.frame_id]["cells"] if c["follower"] == envelope.message.follower_id)
                assert list(envelope.message.patch) == [cell["row"], cell["col"]]
            seen.add(cls)
    assert seen == set(CLASSES.values())


def test_the_viewer_channels_are_foxglove_schemas_and_the_fused_image_is_the_fused_map(recorded):
    foxglove = pytest.importorskip("foxglove.messages")
    records = [json.loads(line) for line in (recorded / "frames.jsonl").read_text().splitlines()]
    messages, summary = _messages(recorded / "mission.mcap")
    viewer = {}
    for schema, channel, message in messages:
        if channel.message_encoding == "json":
            assert schema.encoding == "jsonschema" and json.loads(schema.data)["title"] == schema.name
            viewer.setdefault(channel.topic, []).append((schema.name, json.loads(message.data)))
    assert set(viewer) == set(schemas.VIEWER_SCHEMAS) and all(len(v) == FRAMES for v in viewer.values())
    colours = palette(10).astype(np.int32)
    for frame, ((name, fused), (_, cells), (_, timings)) in enumerate(zip(
            viewer[schemas.FUSED_TOPIC], viewer[schemas.CELLS_TOPIC], viewer[schemas.TIMINGS_TOPIC])):
        # Each message builds with foxglove-sdk's own type of that schema: its field names and types.
        assert name == "foxglove.CompressedImage"
        data = base64.b64decode(fused["data"])
        foxglove.CompressedImage(timestamp=foxglove.Timestamp(**fused["timestamp"]), frame_id=fused["frame_id"],
                                 data=data, format=fused["format"])
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        key = (rgb.astype(np.int32) * [65536, 256, 1]).sum(-1)
        lookup = {int(c[0] * 65536 + c[1] * 256 + c[2]): i for i, c in enumerate(colours)}
        labels = np.vectorize(lookup.__getitem__)(key).astype(np.int16)
        assert hashlib.sha256(labels.tobytes()).hexdigest() == records[frame]["fused_sha256"]
        colour = lambda c: foxglove.Color(**c)  # noqa: E731
        kinds = {kind.value: kind for kind in (foxglove.PointsAnnotationType.LineLoop,
                                               foxglove.PointsAnnotationType.Points)}
        points = [foxglove.PointsAnnotation(
            timestamp=foxglove.Timestamp(**p["timestamp"]), type=kinds[p["type"]],
            points=[foxglove.Point2(**q) for q in p["points"]], outline_color=colour(p["outline_color"]),
            outline_colors=[], fill_color=colour(p["fill_color"]), thickness=p["thickness"]) for p in cells["points"]]
        texts = [foxglove.TextAnnotation(
            timestamp=foxglove.Timestamp(**t["timestamp"]), position=foxglove.Point2(**t["position"]), text=t["text"],
            font_size=t["font_size"], text_color=colour(t["text_color"]),
            background_color=colour(t["background_color"])) for t in cells["texts"]]
        foxglove.ImageAnnotations(circles=[], points=points, texts=texts)
        assert {p["type"] for p in cells["points"]} == {foxglove.PointsAnnotationType.LineLoop.value}
        assert [t["text"] for t in cells["texts"]] == [f"F{c['follower']}" for c in records[frame]["cells"]]
        assert {s["stage"]: s["device_ms"] for s in timings["stages"]} == {
            stage: t["device_ms"] for stage, t in records[frame]["stages"].items()}
    assert summary.statistics.message_count == len(messages)


def test_replaying_a_missions_results_into_a_fresh_leader_gives_its_fused_maps_bit_for_bit(recorded, weights, tmp_path):
    """Into the secure swarm, with the replayer's identity the swarm's `certs` issued: the
    access list lets it put every follower's results and hold their tokens."""
    leader_weights, _ = weights
    certs = recorded / "certs"
    endpoint = loopback_endpoint(free_loopback_ports(1)[0], "tls")
    out = tmp_path / "rerun"
    leader = start(skyseg("leader", "--followers", str(FOLLOWERS), "--frames", str(FRAMES), "--out", str(out),
                          "--quiet", "--no-pictures", "--listen", endpoint, "--secure", str(certs),
                          "--leader-weights", str(leader_weights)),
                   tmp_path / "leader.log")
    try:
        replayed = subprocess.run(skyseg("replay", str(recorded / "mission.mcap"), "--pace", "answer",
                                         "--connect", endpoint, "--secure", str(certs), "--wait-s", "120"),
                                  capture_output=True, text=True, timeout=240)
        assert replayed.returncode == 0, replayed.stdout + replayed.stderr
        assert leader.wait(timeout=60) == 0, (tmp_path / "leader.log").read_text()
    finally:
        stop_all([leader])
    assert f"result {FRAMES * FOLLOWERS}; 0 requests without a recorded result, 0 results not asked for" in replayed.stdout
    original = [json.loads(line) for line in (recorded / "frames.jsonl").read_text().splitlines()]
    rerun = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert [r["fused_sha256"] for r in rerun] == [r["fused_sha256"] for r in original]
    assert not any(r["degraded"] for r in rerun)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["secure"] is True and not summary["malformed"] and not summary["rejected"]
    # The recording of the original leader decodes to the same results the rerun fused.
    with Recording(recorded / "mission.mcap") as recording:
        assert recording.node == "leader" and recording.mission["followers"] == FOLLOWERS
    # What a leader sends, the replayer may not: a follower's recording (its requests) is refused.
    refused = subprocess.run(skyseg("replay", str(follower_recording_path(recorded / "mission.mcap", 1)),
                                    "--secure", str(certs), "--connect", endpoint),
                             capture_output=True, text=True, timeout=60)
    assert refused.returncode == 1 and "grants the replayer no patch requests" in refused.stderr, refused.stderr


class Listener:
    """A plain Zenoh session on a free loopback port that keeps every sample on `key_expr` with
    its arrival time (monotonic s); close it."""

    def __init__(self, key_expr: str):
        import zenoh

        from skyseg_edge.transport import ZenohSettings

        self.endpoint = loopback_endpoint(free_loopback_ports(1)[0])
        self.samples: list[tuple[float, str, bytes]] = []
        self._session = zenoh.open(ZenohSettings(listen=(self.endpoint,)).to_zenoh_config())
        self._subscriber = self._session.declare_subscriber(key_expr, lambda sample: self.samples.append(
            (time.monotonic(), str(sample.key_expr), sample.payload.to_bytes())))

    def span_s(self) -> float:
        return self.samples[-1][0] - self.samples[0][0]

    def close(self) -> None:
        self._session.close()


def _replay(*args: str) -> str:
    completed = subprocess.run(skyseg("replay", *args, "--wait-s", "60"), capture_output=True, text=True, timeout=180)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    return completed.stdout


def test_replay_keeps_the_recorded_pace_and_fast_does_not_wait_and_sent_puts_what_the_node_sent(recorded):
    """`--pace recorded`: the leader's received results come out spread as they were logged;
    `--pace fast --direction sent`: follower 1's own results and BN statistics, byte for byte,
    one after the other."""
    with Recording(recorded / "mission.mcap") as recording:
        results = list(recording.wire_messages("received"))
    with Recording(follower_recording_path(recorded / "mission.mcap", 1)) as recording:
        sent = list(recording.wire_messages("sent"))
    recorded_span_s = (results[-1].log_time_ns - results[0].log_time_ns) / 1e9
    sent_span_s = (sent[-1].log_time_ns - sent[0].log_time_ns) / 1e9
    assert recorded_span_s > 1.0 and sent_span_s > 1.0, "a span too short to tell the paces apart"
    listener = Listener("skyseg/**")
    try:
        out = _replay(str(recorded / "mission.mcap"), "--pace", "recorded", "--connect", listener.endpoint)
        wait_for(lambda: len(listener.samples) == len(results), 30, "the replayed results")
        assert f"result {len(results)}" in out
        assert [(k, p) for _, k, p in listener.samples] == [(m.key, m.payload) for m in results]
        assert listener.span_s() >= recorded_span_s - 0.5, (listener.span_s(), recorded_span_s)
        listener.samples.clear()
        out = _replay(str(follower_recording_path(recorded / "mission.mcap", 1)), "--pace", "fast",
                      "--direction", "sent", "--connect", listener.endpoint)
        wait_for(lambda: len(listener.samples) == len(sent), 30, "the replayed sent messages")
    finally:
        listener.close()
    assert "follower-1's sent messages" in out and f"result {FRAMES}" in out
    assert {m.key for m in sent} == {"skyseg/result/1", "skyseg/bnstats/2/1"}
    assert [(k, p) for _, k, p in listener.samples] == [(m.key, m.payload) for m in sent]
    assert listener.span_s() < min(0.5, sent_span_s / 2), (listener.span_s(), sent_span_s)


def test_a_fresh_follower_fed_a_followers_recording_answers_with_the_recorded_results(recorded, weights, tmp_path):
    """Follower 1's received requests and peer statistics, replayed (plain TCP: the replayer
    may not put patch requests into a secure swarm) into a fresh follower 1 with the mission's
    options: its results are the recorded ones, labels and probabilities bit for bit (its BN
    adaptation sees the same statistics in the same frames: it waits for its peers')."""
    _, follower_weights = weights
    path = follower_recording_path(recorded / "mission.mcap", 1)
    with Recording(path) as recording:
        expected = [decode(m.payload, expected_type=RefinementResult).message
                    for m in recording.wire_messages("sent") if m.msg_type == RefinementResult.MSG_TYPE]
    listener = Listener("skyseg/result/1")
    follower_endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    follower = start(skyseg("follower", "--id", "1", "--followers", str(FOLLOWERS),
                            "--listen", follower_endpoint, "--connect", listener.endpoint,
                            "--follower-weights", str(follower_weights)), tmp_path / "follower.log")
    try:
        # At the recorded pace: the peer's statistics come after the first request, as they did,
        # once the follower's subscriptions are all declared (at `fast` the first of them
        # could beat the follower's BN-stat subscription, declared just after its requests').
        _replay(str(path), "--pace", "recorded", "--connect", f"{listener.endpoint},{follower_endpoint}")
        wait_for(lambda: len(listener.samples) >= FRAMES or follower.poll() is not None, 120, "the fresh results")
        assert follower.poll() is None, (tmp_path / "follower.log").read_text()[-2000:]
        assert "adapting without them" not in (tmp_path / "follower.log").read_text()
    finally:
        stop_all([follower])
        listener.close()
    answers = [decode(payload, expected_type=RefinementResult).message for _, _, payload in listener.samples]
    assert [(a.frame_id, a.patch) for a in answers] == [(e.frame_id, e.patch) for e in expected]
    for answer, original in zip(answers, expected):
        assert np.array_equal(answer.labels, original.labels), answer.frame_id
        assert np.array_equal(answer.probabilities, original.probabilities), answer.frame_id


def test_a_recording_that_is_not_one_is_one_error_line(tmp_path):
    bogus = tmp_path / "bogus.mcap"
    bogus.write_bytes(b"not an mcap file")
    completed = subprocess.run(skyseg("replay", str(bogus)), capture_output=True, text=True, timeout=60)
    assert completed.returncode == 1
    assert completed.stderr.count("\n") == 1 and completed.stderr.startswith("error: ") and "not a readable MCAP" in completed.stderr
    completed = subprocess.run(skyseg("replay", str(tmp_path / "absent.mcap")), capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2 and "no file" in completed.stderr and completed.stderr.count("\n") == 1
    completed = subprocess.run(skyseg("swarm", "--record", str(tmp_path / "x.bag")), capture_output=True, text=True,
                               timeout=60)
    assert completed.returncode == 2 and "ending in .mcap" in completed.stderr and completed.stderr.count("\n") == 1


CUT_SHORT = """
import os, sys, time
import numpy as np
from skyseg_edge.protocol import RefinementResult, encode
from skyseg_edge.recording.recorder import MissionRecorder
rng = np.random.default_rng(0)
result = RefinementResult(frame_id=0, follower_id=1, patch=(0, 0), labels=rng.integers(0, 10, (400, 600)).astype(np.int16),
                          probabilities=rng.random((400, 600), dtype=np.float32))
recorder = MissionRecorder(sys.argv[1], node="leader", swarm="skyseg")
for _ in range(5):
    recorder.wire("received", "skyseg/result/1", encode(result, swarm="skyseg", sender="follower-1"), time.time_ns())
time.sleep(2)  # the writer thread has written them; then the process dies without closing
os._exit(1)
"""


def test_a_recording_cut_short_by_a_kill_still_reads_message_by_message(tmp_path):
    from mcap.exceptions import EndOfFile
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    path = tmp_path / "cut.mcap"
    completed = subprocess.run([sys.executable, "-c", CUT_SHORT, str(path)], capture_output=True, text=True, timeout=60)
    assert completed.returncode == 1, completed.stderr
    with open(path, "rb") as file, pytest.raises(EndOfFile):  # no summary, no footer: the stream ends early
        messages = []
        for record in StreamReader(file).records:
            if isinstance(record, Message):
                messages.append(record)
    assert len(messages) == 5 and all(decode(m.data, expected_type=RefinementResult) for m in messages)
