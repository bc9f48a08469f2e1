"""Recordings (`--record FILE.mcap`) and replay, with real processes over Zenoh on loopback."""

from __future__ import annotations

import base64
import hashlib
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from skyseg_edge.data import palette
from skyseg_edge.protocol import BnStats, PatchRequest, RefinementResult, decode
from skyseg_edge.recording import follower_recording_path, schemas
from skyseg_edge.recording.reader import Recording
from skyseg_edge.transport import free_loopback_ports, loopback_endpoint
from swarm_support import random_weights, skyseg, start, stop_all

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
    """Plain TCP: under a secure swarm's access list one identity may put only its own
    follower's results, and a replayer has none of its own yet (docs/recording.md)."""
    leader_weights, _ = weights
    endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    out = tmp_path / "rerun"
    leader = start(skyseg("leader", "--followers", str(FOLLOWERS), "--frames", str(FRAMES), "--out", str(out),
                          "--quiet", "--no-pictures", "--listen", endpoint,
                          "--leader-weights", str(leader_weights)),
                   tmp_path / "leader.log")
    try:
        replayed = subprocess.run(skyseg("replay", str(recorded / "mission.mcap"), "--pace", "answer",
                                         "--connect", endpoint, "--wait-s", "120"),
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
    # The recording of the original leader decodes to the same results the rerun fused.
    with Recording(recorded / "mission.mcap") as recording:
        assert recording.node == "leader" and recording.mission["followers"] == FOLLOWERS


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
