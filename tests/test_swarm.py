"""The distributed runtime end to end: real leader and follower processes over Zenoh on loopback."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from skyseg_edge.config import MissionConfig
from skyseg_edge.emulation import parse_link_profile
from reference_swarm import InProcessSwarm
from skyseg_edge.models import load_checkpoint
from skyseg_edge.pipeline import FollowerModel, LeaderModel, fuse_frame
from skyseg_edge.transport import free_loopback_ports, loopback_endpoint
from skyseg_edge.world import mission_world
from swarm_support import (
    TEST_FRAMES,
    fly_killing_follower_2,
    frames_written,
    processes_mentioning,
    random_weights,
    skyseg,
    start,
    stop_all,
    wait_for,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return random_weights(tmp_path_factory.mktemp("weights"))


@pytest.fixture(scope="module")
def mission(tmp_path_factory, weights):
    """One L-3F mission with adaptation on, shared by the tests that only read its output."""
    out = tmp_path_factory.mktemp("mission")
    leader, follower = weights
    completed = subprocess.run(
        skyseg("swarm", "--followers", "3", "--frames", str(TEST_FRAMES), "--out", str(out), "--quiet",
               "--leader-weights", str(leader), "--follower-weights", str(follower), "--corruption", "fog",
               "--severity", "3"),
        capture_output=True, text=True, timeout=240,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    return out, completed.stdout


def test_leader_and_three_followers_fly_frames_with_the_papers_byte_counts(mission):
    out, stdout = mission
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == TEST_FRAMES and summary["frames_complete"] == TEST_FRAMES
    assert summary["frames_degraded"] == 0 and summary["followers"] == 3
    assert summary["config"]["secure"] is True, "a swarm is mutually authenticated by default"
    results, bnstats = summary["bytes"]["result"], summary["bytes"]["bnstats"]
    assert results["messages"] == 3 * TEST_FRAMES and results["data_bytes"] == 3 * TEST_FRAMES * 1_440_000
    assert bnstats["messages"] == 6 * TEST_FRAMES and bnstats["data_bytes"] == 6 * TEST_FRAMES * 71_488
    assert summary["bytes_per_follower_per_frame"] == {"result": 1_440_000, "bnstats": 142_976, "bnaggregate": 0}
    assert summary["bytes"]["patch_request"]["messages"] == 3 * TEST_FRAMES
    assert results["payload_bytes"] < results["data_bytes"] * 1.01
    assert summary["fused_shape"] == [800, 1200]
    for stage in ("leader_inference", "selection", "follower_inference", "result_transit", "fusion", "e2e"):
        assert {"p50", "p95", "device_p50", "device_p95"} <= set(summary["latency_ms"][stage])
    assert 0 <= summary["miou"] <= 100
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in records] == list(range(TEST_FRAMES))
    assert all(len(r["cells"]) == 3 and all(c["arrived"] for c in r["cells"]) for r in records)
    assert len(list((out / "frames").glob("frame-*.png"))) == TEST_FRAMES
    assert "per follower per frame: result 1,440,000 B, BN stats 142,976 B" in stdout
    assert "links mutual TLS + access list by identity  messages the nodes refused 0" in stdout
    assert not processes_mentioning(str(out))


def test_a_finished_mission_says_done(mission):
    out, _ = mission
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "done" and "reason" not in status


def test_the_mission_from_a_file_flies_the_same_maps_as_by_flags(mission, weights, tmp_path):
    """`swarm --config mission.toml` with the values the `mission` fixture gives by flags."""
    leader, follower = weights
    (tmp_path / "mission.toml").write_text(
        f'followers = 3\ncorruption = "fog"\nseverity = 3\nleader-weights = "{leader}"\n'
        f'follower-weights = "{follower}"\n\n[swarm]\nframes = {TEST_FRAMES}\nquiet = true\n')
    out = tmp_path / "from-file"
    completed = subprocess.run(skyseg("swarm", "--config", str(tmp_path / "mission.toml"), "--out", str(out)),
                               capture_output=True, text=True, timeout=240)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    by_flags = [r["fused_sha256"] for r in frames_written(mission[0])]
    assert [r["fused_sha256"] for r in frames_written(out)] == by_flags and len(by_flags) == TEST_FRAMES


def test_swarm_fused_maps_equal_the_in_process_pipeline(mission, weights):
    out, _ = mission
    leader_weights, follower_weights = weights
    torch.set_num_threads(1)  # as in every swarm process on this machine
    config = MissionConfig(corruption="fog", severity=3)
    world = mission_world(config)
    swarm = InProcessSwarm(
        world,
        LeaderModel(load_checkpoint(leader_weights), adapt=True),
        {i: FollowerModel(load_checkpoint(follower_weights), adapt=True) for i in (1, 2, 3)},
        config,
    )
    records = frames_written(out)
    for record in records:
        frame = swarm.run_frame(record["frame"])
        assert [(c["follower"], c["row"], c["col"]) for c in record["cells"]] == \
            [(i, c.row, c.col) for i, c in frame.assignment.items()]
        digest = hashlib.sha256(np.ascontiguousarray(frame.fused.labels).tobytes()).hexdigest()
        assert record["fused_sha256"] == digest, f"frame {record['frame']} differs"


def test_a_star_mission_sends_one_bn_payload_each_way_and_fuses_the_in_process_stars_maps(weights, tmp_path):
    """`--bn-topology star` over real processes (mutual TLS and the access list, as by default):
    each follower sends its statistics once, to the leader, and receives one aggregate; the maps
    are the in-process star's bit for bit (the same fp16 mean), which adapts as all-to-all within
    the fp16 rounding of that mean (tests/test_adapt_star.py)."""
    leader_weights, follower_weights = weights
    completed = subprocess.run(
        skyseg("swarm", "--followers", "3", "--frames", str(TEST_FRAMES), "--out", str(tmp_path), "--quiet",
               "--no-pictures", "--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights),
               "--corruption", "fog", "--severity", "3", "--bn-topology", "star"),
        capture_output=True, text=True, timeout=240,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["frames_complete"] == TEST_FRAMES and summary["rejected"] == {}
    assert summary["bytes_per_follower_per_frame"] == {"result": 1_440_000, "bnstats": 71_488, "bnaggregate": 71_488}
    assert summary["bytes"]["bnstats"]["messages"] == summary["bytes"]["bnaggregate"]["messages"] == 3 * TEST_FRAMES
    assert summary["bytes"]["bncall"]["messages"] == 3 * TEST_FRAMES  # the leader calls for each
    assert "BN stats 71,488 B, BN aggregate 71,488 B" in completed.stdout
    torch.set_num_threads(1)
    config = MissionConfig(corruption="fog", severity=3, bn_topology="star")
    swarm = InProcessSwarm(mission_world(config), LeaderModel(load_checkpoint(leader_weights), adapt=True),
                           {i: FollowerModel(load_checkpoint(follower_weights), adapt=True) for i in (1, 2, 3)},
                           config)
    for record in frames_written(tmp_path):
        frame = swarm.run_frame(record["frame"])
        digest = hashlib.sha256(np.ascontiguousarray(frame.fused.labels).tobytes()).hexdigest()
        assert record["fused_sha256"] == digest, f"frame {record['frame']} differs"


def test_in_the_star_the_statistics_wait_for_the_leaders_call_so_no_result_queues_behind_them(weights, tmp_path):
    """Over one shared radio (`rate=24mbit`: every node one half-duplex radio, the leader's takes
    one message at a time) the leader calls for a frame's BN statistics once its results are in
    (`protocol.BnCall`), so the last result of a frame is delivered after the frame's results'
    airtime alone, never after a follower's 71,488 B of statistics as well (24 ms at 24 Mbit/s)."""
    leader_weights, follower_weights = weights
    frames, link_latency_ms = 3, 2.0
    completed = subprocess.run(
        skyseg("swarm", "--followers", "2", "--frames", str(frames), "--out", str(tmp_path), "--quiet",
               "--no-pictures", "--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights),
               "--bn-topology", "star", "--link", f"rate=24mbit,latency={link_latency_ms:g}ms"),
        capture_output=True, text=True, timeout=240,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["frames_complete"] == frames and summary["rejected"] == {}
    assert summary["bytes"]["bncall"]["messages"] == summary["bytes"]["bnstats"]["messages"] == 2 * frames
    assert all(json.loads((tmp_path / f"follower-{i}.json").read_text())["bn_uncalled"] == 0 for i in (1, 2))
    result = summary["bytes"]["result"]
    airtime_ms = parse_link_profile("rate=24mbit").serialisation_ms(result["payload_bytes"] / result["messages"])
    for record in frames_written(tmp_path):
        transits = [record["stages"][f"result_transit/follower-{i}"]["device_ms"] for i in (1, 2)]
        # The first result on the air takes one airtime, the second waits for it: two in all.
        assert max(transits) <= 2 * airtime_ms + link_latency_ms + 1.0, (record["frame"], transits, airtime_ms)


def test_a_compact_wire_mission_sends_at_most_100_kb_per_result_and_fuses_the_papers_labels(weights, tmp_path):
    """`--wire compact` over real processes: results within the target, BN bytes unchanged, the
    leader's map exactly the in-process fusion of the decoded results. Under replacement fusion
    (the random followers' probabilities never beat the leader's) the map is the paper wire's:
    the labels travel losslessly, the confidence as bin midpoints."""
    leader_weights, follower_weights = weights
    completed = subprocess.run(
        skyseg("swarm", "--followers", "3", "--frames", "1", "--out", str(tmp_path), "--quiet", "--no-pictures",
               "--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights),
               "--corruption", "fog", "--severity", "3", "--fusion", "replacement", "--wire", "compact"),
        capture_output=True, text=True, timeout=240,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["frames_complete"] == 1 and summary["rejected"] == {}
    per_follower = summary["bytes_per_follower_per_frame"]
    assert 0 < per_follower["result"] <= 100_000 and per_follower["bnstats"] == 142_976
    torch.set_num_threads(1)
    config = MissionConfig(corruption="fog", severity=3, fusion="replacement", wire="compact")
    swarm = InProcessSwarm(mission_world(config), LeaderModel(load_checkpoint(leader_weights), adapt=True),
                           {i: FollowerModel(load_checkpoint(follower_weights), adapt=True) for i in (1, 2, 3)},
                           config)
    frame = swarm.run_frame(0)
    (record,) = frames_written(tmp_path)
    assert record["fused_sha256"] == hashlib.sha256(np.ascontiguousarray(frame.fused.labels).tobytes()).hexdigest()
    paper = fuse_frame(frame.leader, frame.assignment, {i: (out.labels, out.probabilities)
                                                        for i, out in frame.followers.items()},
                       swarm.world.fused_boxes(frame.scene_index), swarm.world.setup.grid, "replacement")
    refined = paper.source >= 0
    assert refined.mean() > 0.5 and np.array_equal(frame.fused.labels, paper.labels)
    midpoints = (np.arange(16, dtype=np.float32) + 0.5) / 16
    assert np.isin(frame.fused.probabilities[refined], midpoints).all()
    assert np.abs(frame.fused.probabilities - paper.probabilities).max() <= 1 / 32


def test_killing_a_follower_mid_run_degrades_its_cells_and_the_run_ends(tmp_path, weights):
    frames = 6
    records = fly_killing_follower_2(tmp_path, weights, followers=3, frames=frames, after_frames=2)
    assert [r["frame"] for r in records] == list(range(frames))
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["frames"] == frames
    after_kill = records[4:]
    assert all(2 not in r["followers_alive"] for r in after_kill)
    assert all(len(r["cells"]) == 2 and all(c["follower"] != 2 for c in r["cells"]) for r in after_kill)
    assert summary["frames_degraded"] >= 1
    assert not processes_mentioning(str(tmp_path))


def test_a_leader_and_followers_started_by_hand_report_the_whole_swarms_figures(tmp_path, weights):
    """No launcher: the leader asks the followers for their counters over Zenoh, so its own
    summary has the paper's BN-stat figures, and its records the followers' bytes."""
    leader_weights, follower_weights = weights
    endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    common = ["--followers", "3", "--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights)]
    followers = [start(skyseg("follower", "--id", str(i), "--connect", endpoint, "--listen", loopback_endpoint(0),
                              "--report", str(tmp_path / f"follower-{i}.json"), *common),
                       tmp_path / f"follower-{i}.log") for i in (1, 2, 3)]
    leader = start(skyseg("leader", "--frames", str(TEST_FRAMES), "--out", str(tmp_path), "--quiet",
                          "--listen", endpoint, "--no-pictures", *common), tmp_path / "leader.log")
    try:
        assert leader.wait(timeout=240) == 0, (tmp_path / "leader.log").read_text()
        status = json.loads((tmp_path / "status.json").read_text())
        summary = json.loads((tmp_path / "summary.json").read_text())
        for follower in followers:
            follower.send_signal(signal.SIGTERM)
            assert follower.wait(timeout=10) == 0
    finally:
        stop_all([leader, *followers])
    assert status["state"] == "done"
    assert summary["frames"] == TEST_FRAMES and summary["frames_complete"] == TEST_FRAMES
    assert summary["follower_reports"] == ["follower-1", "follower-2", "follower-3"]
    assert summary["followers_unreported"] == []
    bnstats = summary["bytes"]["bnstats"]
    assert bnstats["messages"] == 6 * TEST_FRAMES and bnstats["data_bytes"] == 6 * TEST_FRAMES * 71_488
    assert summary["bytes_per_follower_per_frame"] == {"result": 1_440_000, "bnstats": 142_976, "bnaggregate": 0}
    records = frames_written(tmp_path)
    assert summed_bytes(records, "follower_bytes") == summary["follower_bytes"]
    # What the leader was told is what each follower counted at the end (its --report file).
    for i in (1, 2, 3):
        report = json.loads((tmp_path / f"follower-{i}.json").read_text())
        for direction in ("sent", "received"):
            for link, tally in report[direction]["by_link"].items():
                assert summary["follower_bytes"][direction]["by_link"][link] == tally
        assert report["received"]["by_type"]["bnstats"]["data_bytes"] == 2 * TEST_FRAMES * 71_488


def test_a_follower_that_never_reports_is_named_in_the_summary(tmp_path, weights):
    leader_weights, follower_weights = weights
    endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    common = ["--followers", "2", "--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights)]
    follower = start(skyseg("follower", "--id", "1", "--connect", endpoint, "--listen", loopback_endpoint(0), *common),
                     tmp_path / "follower-1.log")
    leader = start(skyseg("leader", "--frames", "1", "--out", str(tmp_path), "--quiet", "--wait-s", "3",
                          "--listen", endpoint, "--no-pictures", *common), tmp_path / "leader.log")
    try:
        assert leader.wait(timeout=240) == 0, (tmp_path / "leader.log").read_text()
    finally:
        stop_all([leader, follower])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["follower_reports"] == ["follower-1"]
    assert summary["followers_unreported"] == ["follower-2"]
    assert "no report from follower-2" in (tmp_path / "leader.log").read_text()
    assert json.loads((tmp_path / "status.json").read_text())["state"] == "done"


def test_garbage_on_every_key_is_counted_and_nothing_crashes(tmp_path, weights):
    leader_weights, follower_weights = weights
    port = free_loopback_ports(1)[0]
    endpoint = loopback_endpoint(port)
    common = ["--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights)]
    followers = [start(skyseg("follower", "--id", str(i), "--connect", endpoint, "--listen", loopback_endpoint(0),
                              "--report", str(tmp_path / f"follower-{i}.json"), *common),
                       tmp_path / f"follower-{i}.log") for i in (1, 2)]
    injector = start([sys.executable, str(Path(__file__).with_name("garbage_injector.py")), "skyseg", endpoint, "2"],
                     tmp_path / "injector.log")
    leader = start(skyseg("leader", "--followers", "2", "--frames", "3", "--out", str(tmp_path), "--quiet",
                          "--listen", endpoint, "--no-pictures", *common), tmp_path / "leader.log")
    try:
        assert leader.wait(timeout=240) == 0, (tmp_path / "leader.log").read_text()
        for follower in followers:
            started = time.monotonic()
            follower.send_signal(signal.SIGTERM)
            assert follower.wait(timeout=5) == 0
            assert time.monotonic() - started < 5
    finally:
        stop_all([injector, leader, *followers])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["frames"] == 3 and summary["frames_complete"] == 3
    assert summary["malformed"].get("result", 0) > 0
    for i in (1, 2):
        report = json.loads((tmp_path / f"follower-{i}.json").read_text())
        assert report["frames"] == 3
        assert report["malformed"].get("patch", 0) > 0 and report["malformed"].get("bnstats", 0) > 0


def test_a_follower_that_comes_back_rejoins(tmp_path, weights):
    leader_weights, follower_weights = weights
    endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    common = ["--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights)]

    def follower(i, log):
        return start(skyseg("follower", "--id", str(i), "--connect", endpoint, "--listen", loopback_endpoint(0),
                            *common), tmp_path / log)

    first, second = follower(1, "follower-1.log"), follower(2, "follower-2.log")
    leader = start(skyseg("leader", "--followers", "2", "--frames", "12", "--out", str(tmp_path), "--quiet",
                          "--listen", endpoint, "--no-pictures", *common), tmp_path / "leader.log")
    processes = [first, second, leader]
    try:
        wait_for(lambda: len(frames_written(tmp_path)) >= 2, 180, "two frames")
        os.kill(second.pid, signal.SIGKILL)
        wait_for(lambda: any(2 not in r["followers_alive"] for r in frames_written(tmp_path)), 120,
                 "a frame without follower 2")
        processes.append(follower(2, "follower-2-again.log"))
        assert leader.wait(timeout=300) == 0, (tmp_path / "leader.log").read_text()
    finally:
        stop_all(processes)
    records = frames_written(tmp_path)
    assert len(records) == 12
    without = [i for i, r in enumerate(records) if 2 not in r["followers_alive"]]
    assert without and without[-1] < 11, "follower 2 never came back"
    assert any(2 in [c["follower"] for c in r["cells"]] for r in records[without[-1] + 1:])


def summed_bytes(records, key):
    """The records' `key` byte tallies (`leader_bytes`, `follower_bytes`), summed tally by tally."""
    total = {"sent": {"by_type": {}, "by_link": {}}, "received": {"by_type": {}, "by_link": {}}}
    for record in records:
        for direction, views in record[key].items():
            for view, tallies in views.items():
                for name, counts in tallies.items():
                    into = total[direction][view].setdefault(name, {"messages": 0, "data_bytes": 0,
                                                                    "payload_bytes": 0})
                    for field, value in counts.items():
                        into[field] += value
    return total


def test_results_past_the_deadline_are_counted_late_and_every_frame_is_still_fused(tmp_path, weights):
    leader_weights, follower_weights = weights
    completed = subprocess.run(
        skyseg("swarm", "--followers", "2", "--frames", "6", "--out", str(tmp_path), "--quiet", "--no-pictures",
               "--deadline-ms", "1", "--leader-weights", str(leader_weights),
               "--follower-weights", str(follower_weights)),
        capture_output=True, text=True, timeout=240,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    records = frames_written(tmp_path)
    assert summary["frames"] == 6 and summary["frames_degraded"] == 6
    assert all(not any(c["arrived"] for c in r["cells"]) for r in records)
    assert all(r["fused_shape"] == [800, 1200] for r in records)
    # Every follower misses the deadline of its first frame, then is silent (no cells) until its
    # late result arrives: at least one late result, and some frames without cells.
    assert summary["late_results"] >= 1
    # The records account for every byte of the leader's links, late results included.
    assert summed_bytes(records, "leader_bytes") == summary["leader_bytes"]
    # ... and of every follower's links, BN statistics included.
    assert summed_bytes(records, "follower_bytes") == summary["follower_bytes"]
    assert summary["follower_bytes"]["sent"]["by_type"]["bnstats"] == summary["bytes"]["bnstats"]
    assert summary["bytes"]["bnstats"]["messages"] > 0
    for kind, direction in (("patch_request", "sent"), ("result", "received")):
        assert summary["leader_bytes"][direction]["by_type"][kind] == summary["bytes"][kind]
    received = summary["bytes"]["result"]
    assert received["messages"] >= 1 and received["data_bytes"] == received["messages"] * 1_440_000
    # Late results count in the sum and in the divisor: one refinement's data bytes.
    assert summary["bytes_per_follower_per_frame"]["result"] == 1_440_000
    links = summary["leader_bytes"]["received"]["by_link"]
    assert set(links) <= {"follower-1->leader", "follower-2->leader"}
    assert sum(t["data_bytes"] for t in links.values()) == received["data_bytes"]
    requests = summary["leader_bytes"]["sent"]["by_link"]
    cells = sum(len(r["cells"]) for r in records)
    assert sum(t["messages"] for t in requests.values()) == summary["bytes"]["patch_request"]["messages"] == cells
    assert 2 <= cells < 12, "a follower that missed a deadline is given no cells until it answers"
