"""The emulation in the running swarm: device-clock frame latency and shared-channel transfers."""

from __future__ import annotations

import json
import subprocess

import pytest

from swarm_support import random_weights, skyseg

#: The paper's TX2 figures (DESIGN section 1): leader SegFormer-B1 and follower DeepLabv3+ at 600x400.
LEADER_TX2_MS = 374.333
FOLLOWER_TX2_MS = 172.614

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return random_weights(tmp_path_factory.mktemp("weights"))


def fly(out, weights, link):
    leader, follower = weights
    completed = subprocess.run(
        skyseg("swarm", "--followers", "3", "--frames", "2", "--out", str(out), "--quiet", "--no-pictures",
               "--board", "tx2-maxn", "--link", link,
               "--leader-weights", str(leader), "--follower-weights", str(follower)),
        capture_output=True, text=True, timeout=240,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    return json.loads((out / "summary.json").read_text()), [
        json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def ideal(tmp_path_factory, weights):
    return fly(tmp_path_factory.mktemp("ideal"), weights, "ideal")


def test_l3f_device_latency_is_the_papers_leader_plus_follower_plus_fusion(ideal):
    summary, records = ideal
    for record in records:
        stages = record["stages"]
        expected_ms = LEADER_TX2_MS + FOLLOWER_TX2_MS + stages["fusion"]["device_ms"]
        assert stages["e2e"]["device_ms"] == pytest.approx(expected_ms, rel=0.05)
        assert all("device_ms" in times and "wall_ms" in times for times in stages.values())
    assert summary["latency_ms"]["leader_inference"]["device_p50"] == pytest.approx(LEADER_TX2_MS, abs=0.1)
    assert summary["latency_ms"]["follower_inference"]["device_p50"] == pytest.approx(FOLLOWER_TX2_MS, abs=0.1)


def test_a_shared_24_mbit_channel_adds_the_transfer_of_three_results(tmp_path, weights, ideal):
    ideal_summary, ideal_records = ideal
    shared_summary, shared_records = fly(tmp_path, weights, "rate=24mbit,shared=yes")
    result_payload = shared_summary["bytes"]["result"]["payload_bytes"] / shared_summary["bytes"]["result"]["messages"]
    three_results_ms = 3 * result_payload * 8 / 24e6 * 1000
    for ideal_record, shared_record in zip(ideal_records, shared_records):
        grown = shared_record["stages"]["e2e"]["device_ms"] - ideal_record["stages"]["e2e"]["device_ms"]
        assert grown == pytest.approx(three_results_ms, rel=0.05)
        transits = sorted(v["device_ms"] for k, v in shared_record["stages"].items() if k.startswith("result_transit/"))
        assert transits[-1] == pytest.approx(three_results_ms, rel=0.05)
    stage = shared_summary["latency_ms"]["result_transit"]
    assert stage["device_p95"] > stage["device_p50"] > ideal_summary["latency_ms"]["result_transit"]["device_p50"]
