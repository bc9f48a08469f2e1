"""`--pace realtime` in the running swarm: the radio on the wall clock, the deadline on the device
clock, and overruns reported when the host cannot keep up."""

from __future__ import annotations

import json
import subprocess

import pytest

from swarm_support import random_weights, skyseg

pytestmark = pytest.mark.slow

#: The slower of the paper's boards: this host keeps up with its leader, not quite its follower.
BOARD = "tx2-maxq"


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return random_weights(tmp_path_factory.mktemp("weights"))


def fly(out, weights, *options, followers=1, frames=4):
    leader, follower = weights
    completed = subprocess.run(
        skyseg("swarm", "--followers", str(followers), "--frames", str(frames), "--out", str(out), "--quiet",
               "--no-pictures", "--leader-weights", str(leader), "--follower-weights", str(follower), *options),
        capture_output=True, text=True, timeout=400,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    summary = json.loads((out / "summary.json").read_text())
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    return summary, records, completed.stdout


def host_excess_ms(record: dict) -> float:
    """What the host could not keep up with in one frame, on its critical path: the follower's
    overruns (nothing after them has slack), and the leader's capture, upsampling and forward
    pass beyond the pass's device time."""
    stages = record["stages"]
    follower = sum(max(0.0, t["wall_ms"] - t["device_ms"]) for name, t in stages.items()
                   if name.split("/")[0] in ("follower_capture", "follower_inference", "follower_postprocess"))
    leader_wall = sum(stages[name]["wall_ms"] for name in ("leader_capture", "leader_inference", "upsample"))
    return follower + max(0.0, leader_wall - stages["leader_inference"]["device_ms"])


@pytest.mark.parametrize("link", ["wifi-a2a", "rate=12mbit,latency=20ms"])
def test_in_real_time_the_wall_clock_takes_what_the_device_clock_says(tmp_path, weights, link):
    paced, records, _ = fly(tmp_path / "paced", weights, "--board", BOARD, "--link", link, "--pace", "realtime")
    transit = paced["latency_ms"]["result_transit"]
    assert transit["p50"] == pytest.approx(transit["device_p50"], rel=0.10), transit
    # This host's follower (DeepLabv3+ at 600x400 on one core) is slower than a TX2 at MAXQ: but
    # for that overrun, the frame lasts on the wall clock what it lasts on the device clock.
    for record in records:
        e2e = record["stages"]["e2e"]
        assert e2e["wall_ms"] - host_excess_ms(record) == pytest.approx(e2e["device_ms"], rel=0.15), record["stages"]
    unpaced, _, _ = fly(tmp_path / "unpaced", weights, "--board", BOARD, "--link", link)
    transit = unpaced["latency_ms"]["result_transit"]
    assert transit["p50"] < 0.5 * transit["device_p50"], "without real time the radio is loopback on the wall clock"


def test_a_deadline_shorter_than_the_transit_degrades_the_same_frames_in_real_time_or_not(tmp_path, weights):
    # At 4 Mbit/s a 1.44 MB result takes about 2.9 s on the radio: a 2 s deadline is missed on
    # the device clock, though without real time the result reaches this host well within 2 s.
    options = ["--board", BOARD, "--link", "rate=4mbit,latency=20ms", "--deadline-ms", "2000"]
    unpaced_summary, unpaced, _ = fly(tmp_path / "unpaced", weights, *options, frames=3)
    _, paced, _ = fly(tmp_path / "paced", weights, *options, "--pace", "realtime", frames=3)
    assert [r["degraded"] for r in paced] == [r["degraded"] for r in unpaced] == [True] * 3
    assert all(not c["arrived"] for records in (paced, unpaced) for r in records for c in r["cells"])
    # Without real time every result came, in wall time, before the deadline: late on the device clock.
    assert unpaced_summary["late_results"] == 3
    assert all(r["stages"]["result_wait"]["wall_ms"] < 2000 for r in unpaced)


def test_overruns_are_counted_and_shown_when_the_host_cannot_keep_up(tmp_path, weights):
    summary, records, printed = fly(tmp_path, weights, "--board", "tx2-maxn", "--pace", "realtime",
                                    followers=3, frames=2)
    overruns = summary["overruns"]
    assert overruns["frames"] == sum(1 for r in records if r["overrun_stages"]) > 0
    assert overruns["per_stage"].get("leader_inference", 0) > 0
    assert overruns["wall_behind_device_ms"] > 0
    assert "overran its device time" in printed
