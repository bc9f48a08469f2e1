"""The leader segmenting the next frame while it finishes this one (`--pipeline`), end to end: real leader and follower processes.

The same L-2F mission is flown unpipelined and pipelined: the fused maps are bit-identical, no
frame is late or degraded on the ideal links, and the device clock shows the overlap (higher
frames per second at about the same frame latency). Over a link slower than the forward pass a
pipelined frame waits for nothing once captured. A follower killed mid-mission still leaves
every frame fused.
"""

from __future__ import annotations

import json
import subprocess

import pytest

from skyseg_edge.nodes import stages
from swarm_support import fly_killing_follower_2, frames_written, processes_mentioning, random_weights, skyseg

pytestmark = pytest.mark.slow

#: Enough frames that the overlap shows in the fps beside the pipeline's first and last frame.
FRAMES = 6


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return random_weights(tmp_path_factory.mktemp("weights"))


def fly(out, weights, *extra: str) -> tuple[dict, list[dict], str]:
    leader, follower = weights
    completed = subprocess.run(
        skyseg("swarm", "--followers", "2", "--frames", str(FRAMES), "--out", str(out), "--quiet", "--no-pictures",
               "--board", "tx2-maxn", "--leader-weights", str(leader), "--follower-weights", str(follower),
               *extra),
        capture_output=True, text=True, timeout=300,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    return json.loads((out / "summary.json").read_text()), frames_written(out), completed.stdout


@pytest.fixture(scope="module")
def missions(tmp_path_factory, weights):
    """The same mission unpipelined and pipelined: {mode: (summary, records, stdout)}."""
    return {"off": fly(tmp_path_factory.mktemp("unpipelined"), weights),
            "on": fly(tmp_path_factory.mktemp("pipelined"), weights, "--pipeline")}


def test_pipelined_frames_fuse_the_same_maps_with_none_late_or_degraded(missions):
    (summary_off, off, _), (summary_on, on, _) = missions["off"], missions["on"]
    assert [r["frame"] for r in on] == list(range(FRAMES))
    assert [r["fused_sha256"] for r in on] == [r["fused_sha256"] for r in off]
    for summary in (summary_on, summary_off):
        assert summary["frames_complete"] == FRAMES and summary["late_results"] == 0
        assert not summary["rejected"]
    assert all(all(c["arrived"] for c in r["cells"]) and len(r["cells"]) == 2 for r in on)
    assert summary_on["config"]["pipeline"] is True and summary_off["config"]["pipeline"] is False
    # Pipelined, a segmented frame may wait for the leader to finish the previous one; unpipelined
    # there is no such stage.
    assert all(r["stages"][stages.PREVIOUS_FRAME]["device_ms"] >= 0 for r in on)
    assert not any(stages.PREVIOUS_FRAME in r["stages"] for r in off)
    # The leader's stages and that wait make up each frame's e2e on the device clock.
    for record in on:
        own = sum(record["stages"][name]["device_ms"] for name in (*stages.LEADER_STAGES, stages.PREVIOUS_FRAME))
        assert own == pytest.approx(record["stages"]["e2e"]["device_ms"], abs=0.01)


def test_pipelined_frames_per_second_are_higher_on_the_device_clock(missions):
    (summary_off, off, stdout_off), (summary_on, on, stdout_on) = missions["off"], missions["on"]
    rate_off, rate_on = summary_off["throughput"], summary_on["throughput"]
    assert rate_on["frames"] == rate_off["frames"] == FRAMES
    assert rate_on["device_fps"] > 1.2 * rate_off["device_fps"], (rate_on, rate_off)
    # The next frame's forward pass runs beside this frame's finish, not before it: a frame takes
    # about as long as unpipelined (waiting for the next forward pass first would add 374 ms).
    e2e_ms = {mode: sorted(r["stages"]["e2e"]["device_ms"] for r in records)[FRAMES // 2]
              for mode, records in (("off", off), ("on", on))}
    assert e2e_ms["on"] < 1.25 * e2e_ms["off"], e2e_ms
    for rate in (rate_on, rate_off):
        assert rate["device_fps"] == pytest.approx(FRAMES / (rate["device_span_ms"] / 1000.0), rel=1e-3)
        assert rate["wall_fps"] == pytest.approx(FRAMES / (rate["wall_span_ms"] / 1000.0), rel=1e-3)
    # Unpipelined, the leader's clock moves only inside frames: the span is their e2e times end
    # to end. Pipelined, the frames overlap: the span is shorter than their sum.
    e2e_off = sum(r["stages"]["e2e"]["device_ms"] for r in off)
    assert rate_off["device_span_ms"] == pytest.approx(e2e_off, abs=0.01)
    assert rate_on["device_span_ms"] < sum(r["stages"]["e2e"]["device_ms"] for r in on)
    assert "throughput pipelined (--pipeline): device" in stdout_on
    assert "throughput unpipelined: device" in stdout_off


def test_on_a_link_bound_swarm_the_next_capture_waits_so_a_pipelined_frame_is_no_older(tmp_path, weights):
    """Over the shared 24 Mbit/s channel two paper results take longer than the leader's forward
    pass: the next frame is captured as late as lets its forward pass end at this frame's fusion
    (`LeaderNode.next_capture_device_ms`), so it does not wait, segmented, for the link (which
    would add the link's surplus over the forward pass, about 750 ms, to every frame's e2e)."""
    summary, records, _ = fly(tmp_path, weights, "--link", "wifi-a2a", "--pipeline")
    assert summary["frames_complete"] == FRAMES and summary["late_results"] == 0
    # From the third frame on (the first finished frame sets the timing) no frame waits for the
    # previous one beyond a few ms: a frame's e2e is its own stages, as unpipelined. (Captured at
    # once, each would wait about 750 ms here.)
    assert all(r["stages"][stages.PREVIOUS_FRAME]["device_ms"] < 50 for r in records[2:]), [
        r["stages"][stages.PREVIOUS_FRAME] for r in records]
    # Unpipelined, the span would be the frames' e2e times end to end; the overlap still buys
    # the forward pass of every frame but the first.
    span_ms = summary["throughput"]["device_span_ms"]
    assert span_ms < sum(r["stages"]["e2e"]["device_ms"] for r in records) / 1.15


def test_a_follower_killed_mid_mission_leaves_the_pipelined_leader_fusing_every_frame(tmp_path, weights):
    frames = 5
    records = fly_killing_follower_2(tmp_path, weights, followers=2, frames=frames, after_frames=1,
                                     extra=("--pipeline",))
    assert [r["frame"] for r in records] == list(range(frames))
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["frames"] == frames and summary["frames_degraded"] >= 1
    assert records[-1]["degraded"] and 2 not in records[-1]["followers_alive"]
    assert all(c["follower"] == 1 for c in records[-1]["cells"])
    # No frame waited out the deadline for the dead follower: liveliness ends the wait.
    assert all(r["stages"]["result_wait"]["wall_ms"] < 8000 for r in records)
    assert not processes_mentioning(str(tmp_path))
