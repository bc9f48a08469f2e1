"""Faults an outsider or an operator can cause, flown with real processes: messages valid in shape
but wrong in meaning, members that do not exist, a second process with a live id, a follower
whose host vanished, floods, a member sharing extreme BN statistics.

Each mission is a leader and two followers started by hand (as on two UAVs) beside the attacker
`meaning_attacker.py`; the clean missions of the same seeds are the references.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from swarm_support import frames_written, random_weights, skyseg, start, stop_all, wait_for
from skyseg_edge.transport import free_loopback_ports, loopback_endpoint

pytestmark = pytest.mark.slow

FRAMES = 4
ATTACKER = str(Path(__file__).with_name("meaning_attacker.py"))


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return random_weights(tmp_path_factory.mktemp("weights"))


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def fly(out: Path, weights, *, attacks: str = "", adapt: bool = True, followers: int = 2,
        mission: tuple[str, ...] = ()) -> dict:
    """A leader and followers 1..`followers` (2 unless said) flying FRAMES frames (with the
    attacker if `attacks`; `mission`: more mission options for every node); the summary, the frame
    records, the follower reports and the leader's peak resident memory."""
    endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    leader_weights, follower_weights = weights
    ids = range(1, followers + 1)
    common = ["--followers", str(followers), "--leader-weights", str(leader_weights), "--follower-weights",
              str(follower_weights), "--scene-cache", str(out.parent / "scenes"), *([] if adapt else ["--no-adapt"]),
              *mission]
    followers = [start(skyseg("follower", "--id", str(i), "--connect", endpoint, "--listen", loopback_endpoint(0),
                              "--report", str(out / f"follower-{i}.json"), *common), out / f"follower-{i}.log")
                 for i in ids]
    processes = list(followers)
    if attacks:
        processes.append(start([sys.executable, ATTACKER, "skyseg", endpoint, attacks], out / "attacker.log"))
    leader = start(skyseg("leader", "--frames", str(FRAMES), "--out", str(out), "--quiet", "--listen", endpoint,
                          "--no-pictures", *common), out / "leader.log")
    processes.append(leader)
    peak_mib = 0.0
    try:
        deadline = time.monotonic() + 300
        while leader.poll() is None and time.monotonic() < deadline:
            peak_mib = max(peak_mib, rss_mib(leader.pid))
            time.sleep(0.1)
        assert leader.wait(timeout=1) == 0, (out / "leader.log").read_text()[-3000:]
        for follower in followers:
            follower.terminate()
            assert follower.wait(timeout=10) == 0, "a follower crashed"
    finally:
        stop_all(processes)
    return {
        "summary": json.loads((out / "summary.json").read_text()),
        "records": frames_written(out),
        "reports": {i: json.loads((out / f"follower-{i}.json").read_text()) for i in ids},
        "peak_mib": peak_mib,
    }


def hashes(run: dict) -> list[str]:
    return [r["fused_sha256"] for r in run["records"]]


def e2e_p50_ms(run: dict) -> float:
    return float(np.median([r["stages"]["e2e"]["wall_ms"] for r in run["records"]]))


@pytest.fixture(scope="module")
def clean_without_adaptation(tmp_path_factory, weights):
    return fly(tmp_path_factory.mktemp("clean-no-adapt"), weights, adapt=False)


def test_requests_wrong_in_meaning_are_rejected_and_change_no_frame(tmp_path, weights, clean_without_adaptation):
    attacked = fly(tmp_path, weights, attacks="requests", adapt=False)
    summary = attacked["summary"]
    assert summary["frames"] == FRAMES and summary["frames_complete"] == FRAMES
    assert hashes(attacked) == hashes(clean_without_adaptation), "with --no-adapt every frame is bit-identical"
    rejected = attacked["reports"][2]["rejected"]["patch"]
    assert rejected.get("scene_index", 0) > 0 and rejected.get("box_gps", 0) > 0, rejected
    # The far-ahead request is valid in every field, so follower 2 refines it; the leader refuses
    # the result of a frame it has not flown, and follower 2 goes on serving the real frames.
    assert summary["rejected"].get("result", {}).get("frame_id", 0) == 1
    assert attacked["reports"][2]["frames"] == FRAMES + 1


def test_fake_members_are_ignored_and_cost_no_time(tmp_path, weights, clean_without_adaptation):
    attacked = fly(tmp_path, weights, attacks="tokens", adapt=False)
    summary = attacked["summary"]
    assert summary["frames_complete"] == FRAMES
    assert hashes(attacked) == hashes(clean_without_adaptation)
    # Followers 0 and 1000 are no members, for the leader and for each of the two followers.
    assert summary["rejected"]["alive"] == {"not_member": 2 * 3}, summary["rejected"]
    assert all(r["followers_alive"] == [1, 2] for r in attacked["records"])
    # Fake members used to cost every frame the whole deadline (20 s instead of about 1 s).
    clean_ms, attacked_ms = e2e_p50_ms(clean_without_adaptation), e2e_p50_ms(attacked)
    assert attacked_ms <= 1.2 * clean_ms + 250, (clean_ms, attacked_ms)


def test_a_result_without_stage_timings_is_fused_not_fatal(tmp_path, weights):
    attacked = fly(tmp_path, weights, attacks="results", adapt=False)
    assert attacked["summary"]["frames"] == FRAMES


def test_a_flood_drops_no_real_message_and_memory_stays_bounded(tmp_path_factory, weights):
    clean = fly(tmp_path_factory.mktemp("clean"), weights)
    attacked = fly(tmp_path_factory.mktemp("flood"), weights, attacks="flood")
    summary = attacked["summary"]
    assert summary["frames_complete"] == FRAMES
    assert summary["rejected"]["result"].get("too_large", 0) > 0
    for report in attacked["reports"].values():
        assert report["rejected"]["bnstats"].get("not_member", 0) > 0
        assert report["dropped"].get("bnstats", 0) == 0 and report["frames_without_peers"] == 0
        assert report["received"]["by_type"]["bnstats"]["messages"] == FRAMES
    assert attacked["peak_mib"] < 1024, attacked["peak_mib"]
    assert abs(summary["miou"] - clean["summary"]["miou"]) <= 0.5
    assert hashes(attacked) == hashes(clean), "no real message was lost, so no frame changed"


def test_the_bn_gate_keeps_a_member_sharing_extreme_bn_statistics_out(tmp_path_factory):
    """Followers 1 and 2 of an L-3F swarm get follower 3's statistics extreme (the attacker speaks
    for follower 3, as a faulty follower 3 would): with the BN gate (a node's default) each
    follower refuses them as implausible and the mission keeps its mIoU within a point of the
    honest one; without it (`--no-bn-gate`, the paper's mean) the mission loses far more. The
    shipped checkpoints, so that the mIoU means something."""
    from skyseg_edge.models import DEFAULT_WEIGHTS

    shipped = (DEFAULT_WEIGHTS["leader"], DEFAULT_WEIGHTS["follower"])
    honest = fly(tmp_path_factory.mktemp("honest"), shipped, followers=3)
    defended = fly(tmp_path_factory.mktemp("gate"), shipped, followers=3, attacks="bnstats")
    undefended = fly(tmp_path_factory.mktemp("no-gate"), shipped, followers=3, attacks="bnstats",
                     mission=("--no-bn-gate",))
    for attacked in (defended, undefended):
        assert attacked["summary"]["frames_complete"] == FRAMES
    for i in (1, 2):
        assert undefended["reports"][i]["received"]["by_type"]["bnstats"]["messages"] > 2 * FRAMES, \
            "the extreme statistics reached the follower"
        assert defended["reports"][i]["rejected"]["bnstats"].get("implausible", 0) > 0, "refused by the gate"
        assert "implausible" not in undefended["reports"][i]["rejected"].get("bnstats", {})
        assert "implausible" not in honest["reports"][i]["rejected"].get("bnstats", {})
    drop = honest["summary"]["miou"] - defended["summary"]["miou"]
    drop_without = honest["summary"]["miou"] - undefended["summary"]["miou"]
    assert drop <= 1.0, (honest["summary"]["miou"], defended["summary"]["miou"])
    assert drop_without > 5.0, (honest["summary"]["miou"], undefended["summary"]["miou"])


def test_a_second_process_with_a_live_id_refuses_to_start(tmp_path, weights):
    endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    leader_weights, follower_weights = weights
    common = ["--followers", "2", "--follower-weights", str(follower_weights)]
    first = start(skyseg("follower", "--id", "2", "--listen", endpoint, "-v", *common), tmp_path / "first.log")
    try:
        wait_for(lambda: "ready" in (tmp_path / "first.log").read_text(), 120, "the first follower 2")
        started = time.monotonic()
        second = start(skyseg("follower", "--id", "2", "--connect", endpoint, "--listen", loopback_endpoint(0),
                              *common), tmp_path / "second.log")
        code = second.wait(timeout=30)
        took_s = time.monotonic() - started
        assert code != 0
        assert "already flying" in (tmp_path / "second.log").read_text()
        assert took_s < 5, f"the duplicate took {took_s:.1f} s to refuse"
        assert first.poll() is None, "the first follower 2 keeps flying"
    finally:
        stop_all([first])


def test_a_vanished_follower_is_waited_out_and_stops_when_it_comes_back(tmp_path, weights):
    """A SIGSTOPped follower 2 stands for a host that vanished: its restart elsewhere waits, with
    a warning, until the leader drops the old token at the end of its lease, then flies; the old
    process, resumed, finds the newer holder of its id and exits 1 with one line."""
    from skyseg_edge.transport import Transport, ZenohSettings

    endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    common = ["--followers", "2", "--follower-weights", str(weights[1])]
    old_log, new_log = tmp_path / "old.log", tmp_path / "new.log"
    processes = []
    with Transport(ZenohSettings(listen=[endpoint]), swarm="skyseg", role="leader", node_id=0, followers=2) as leader:
        leader.announce()
        try:
            old = start(skyseg("follower", "--id", "2", "--connect", endpoint, "--listen", loopback_endpoint(0),
                               *common), old_log)
            processes.append(old)
            wait_for(lambda: leader.alive_followers() == {2}, 120, "the first follower 2")
            old.send_signal(signal.SIGSTOP)
            new = start(skyseg("follower", "--id", "2", "--connect", endpoint, "--listen", loopback_endpoint(0),
                               *common, "-v"), new_log)
            processes.append(new)
            wait_for(lambda: "ready" in new_log.read_text(), 120, "the restarted follower 2")
            said = new_log.read_text()
            assert "the leader still sees another holder of this id" in said
            assert "the leader dropped the unreachable holder" in said
            old.send_signal(signal.SIGCONT)
            assert old.wait(timeout=60) == 1, old_log.read_text()[-2000:]
            said = old_log.read_text()
            assert "took follower-2 of swarm 'skyseg' over" in said and "Traceback" not in said, said
            assert new.poll() is None, "the restarted follower keeps flying"
        finally:
            for process in processes:
                process.send_signal(signal.SIGCONT)
            stop_all(processes)
