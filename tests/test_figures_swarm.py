"""A real swarm whose deadline makes results late: the frame records account for every byte of
the leader's links, and the summary's figures follow from them."""

from __future__ import annotations

import json
import subprocess

import pytest

from swarm_support import frames_written, random_weights, skyseg

pytestmark = pytest.mark.slow

RESULT_BYTES = 600 * 400 * 6


def summed(records):
    """The records' `leader_bytes`, summed tally by tally."""
    total = {"sent": {"by_type": {}, "by_link": {}}, "received": {"by_type": {}, "by_link": {}}}
    for record in records:
        for direction, views in record["leader_bytes"].items():
            for view, tallies in views.items():
                for name, counts in tallies.items():
                    into = total[direction][view].setdefault(name, {"messages": 0, "data_bytes": 0,
                                                                    "payload_bytes": 0})
                    for field, value in counts.items():
                        into[field] += value
    return total


def test_late_results_frame_records_sum_to_the_summary_for_every_type_and_link(tmp_path):
    (tmp_path / "weights").mkdir()
    leader_weights, follower_weights = random_weights(tmp_path / "weights")
    out = tmp_path / "mission"
    completed = subprocess.run(
        skyseg("swarm", "--followers", "2", "--frames", "4", "--out", str(out), "--quiet", "--no-pictures",
               "--deadline-ms", "1", "--leader-weights", str(leader_weights),
               "--follower-weights", str(follower_weights)),
        capture_output=True, text=True, timeout=240,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    summary = json.loads((out / "summary.json").read_text())
    records = frames_written(out)
    assert len(records) == 4 and summary["late_results"] >= 1

    assert summed(records) == summary["leader_bytes"]
    for kind, direction in (("patch_request", "sent"), ("result", "received")):
        assert summary["leader_bytes"][direction]["by_type"][kind] == summary["bytes"][kind]
    received = summary["bytes"]["result"]
    assert received["messages"] >= 1 and received["data_bytes"] == received["messages"] * RESULT_BYTES
    # Late results count in the sum and in the divisor: one refinement's data bytes.
    assert summary["bytes_per_follower_per_frame"]["result"] == RESULT_BYTES
    links = summary["leader_bytes"]["received"]["by_link"]
    assert set(links) <= {"follower-1->leader", "follower-2->leader"}
    assert sum(t["data_bytes"] for t in links.values()) == received["data_bytes"]
    requests = summary["leader_bytes"]["sent"]["by_link"]
    assert sum(t["messages"] for t in requests.values()) == summary["bytes"]["patch_request"]["messages"] == 8
    assert summary["frames_degraded"] == 4 and summary["frames_complete"] == 0
