"""The fault suites (`chaos`, `soak`, `fuzz`): their helpers, the fuzzer's mutations, and a smoke
run of each `--quick` on the real swarm (about 35 s, 45 s and 50 s on 2 cores).

The smoke runs check that a suite writes its figures and that its exit status says what they
say; the figures that must hold (no crash, no frame lost, nothing left behind) are their own
tests, so a node bug shows as that test failing, not as a broken suite.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from bench import chaos, nodes, soak
from bench.fuzz_injector import KINDS, Mutator, Observed
from skyseg_edge.protocol import DecodeError, decode
from skyseg_edge.transport import keys
from swarm_support import random_weights

REPO_ROOT = Path(__file__).resolve().parents[1]


# -- helpers ------------------------------------------------------------------------------------


def test_crash_lines_find_the_exception_of_every_traceback(tmp_path):
    log = tmp_path / "node.log"
    log.write_text("starting\nTraceback (most recent call last):\n  File \"x.py\", line 1, in <module>\n"
                   "    f()\nValueError: expected non-negative integer\nagain\n"
                   "Traceback (most recent call last):\n  File \"y.py\", line 2\nKeyError: 'capture_wall_ms'\n"
                   "error: IndexError: scene 9 out of range (run with -v for the traceback)\n")
    assert nodes.crash_lines(log) == ["ValueError: expected non-negative integer", "KeyError: 'capture_wall_ms'",
                                      "error: IndexError: scene 9 out of range (run with -v for the traceback)"]
    assert nodes.crash_lines(tmp_path / "missing.log") == []


def test_memory_growth_is_taken_between_the_warm_up_and_the_end():
    frames = 100  # warm-up at frame 10, windows of 10 frames
    samples = [{"frames": done, "rss_kib": {"leader": 1000 + (50 if done >= 10 else 0) + 2 * done}}
               for done in range(0, frames + 1)]
    figures = soak.memory_figures(samples, frames)["leader"]
    assert figures["warmup_kib"] == 1079  # median of frames 10..19: 1050 + 2 * 14.5
    assert figures["end_kib"] == 1239  # median of frames 90..99
    assert figures["growth_pct"] == pytest.approx(100 * 160 / 1079, abs=0.01)
    assert figures["trend_mib_per_100_frames"] == pytest.approx(200 / 1024, abs=0.01)
    assert figures["peak_kib"] == 1250
    assert soak.memory_figures([{"frames": 3, "rss_kib": {"leader": 5}}], frames)["leader"]["growth_pct"] is None


def test_lost_on_link_and_refusals_are_read_from_the_reports():
    reports = [{"lost_on_link": {"by_type": {"result": {"messages": 2}}}},
               {"lost_on_link": {"by_type": {"result": {"messages": 1}, "bnstats": {"messages": 4}}}}, {}]
    assert nodes.lost_on_link(reports) == {"bnstats": 4, "result": 3}
    report = {"malformed": {"patch": 3}, "dropped": {}, "rejected": {"patch": {"scene": 2}}, "stale_requests": 1}
    assert nodes.rejection_counts(report) == {"malformed": {"patch": 3}, "dropped": {},
                                              "rejected": {"patch": {"scene": 2}}, "stale_requests": 1}


# -- the fuzzer's inputs --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def inputs():
    mutator = Mutator("skyseg", 3, np.random.default_rng(5), Observed())
    made = {kind: [mutator.make(kind, 1 + i % 3) for i in range(1500)] for kind in KINDS}
    return made


def _outcomes(payloads, expected_type):
    outcome = Counter()
    for _, payload in payloads:
        try:
            decode(payload, expected_type=expected_type, num_classes=10)
            outcome["valid"] += 1
        except DecodeError:
            outcome["rejected"] += 1
    return outcome


def test_the_fuzzer_mutates_real_messages_and_most_still_decode(inputs):
    """Mostly well-formed but wrong messages (the inputs that reach a node's logic), the rest
    refused by the decoder; never only random bytes."""
    from skyseg_edge.protocol import BnStats, PatchRequest, RefinementResult

    for kind, cls in ((keys.PATCH, PatchRequest), (keys.RESULT, RefinementResult), (keys.BNSTATS, BnStats)):
        outcome = _outcomes(inputs[kind], cls)
        assert outcome["valid"] > 0.3 * len(inputs[kind]), (kind, outcome)
        assert outcome["rejected"] > 0.1 * len(inputs[kind]), (kind, outcome)


def test_the_fuzzer_covers_fields_header_and_bytes(inputs):
    names = {name for kind in KINDS for name, _ in inputs[kind]}
    for expected in ("patch.scene_out_of_range", "patch.box_outside", "patch.participants_strangers",
                     "patch.frame_far_future", "patch.capture_large", "result.small.no_timings",
                     "result.small.shape_transposed", "result.small.frame_next", "bnstats.channels_fewer",
                     "bnstats.means_inf", "bnstats.frame_future"):
        assert expected in names, expected
    suffixes = {name.split("+", 1)[1] for name in names if "+" in name}
    assert {"truncated", "bit_flips_header", "header_schema", "header_missing_field", "random_bytes"} <= suffixes
    assert any(suffix.startswith("arrays_") for suffix in suffixes)


def test_a_patch_request_outside_the_scene_is_well_formed(inputs):
    """The kind of input that crashed a follower: it passes the decoder, so only the node can refuse it."""
    from skyseg_edge.protocol import PatchRequest

    outside = [payload for name, payload in inputs[keys.PATCH] if name == "patch.box_outside"]
    assert outside
    message = decode(outside[0], expected_type=PatchRequest).message
    assert message.box[0] >= 10**6


# -- smoke runs of the real swarm -----------------------------------------------------------------


def test_a_fault_kind_not_yet_injected_comes_when_the_restarted_leaders_frames_run_short():
    # Before the leader restart the whole mission is still ahead: only the random gap counts.
    assert not chaos.fault_due(False, 3, None) and chaos.fault_due(True, 0, None)
    # After it: three kinds missing are due with six frames left, not with seven; none on the last frame.
    assert chaos.fault_due(False, 3, 6) and not chaos.fault_due(False, 3, 7)
    assert chaos.fault_due(False, 1, 2) and not chaos.fault_due(False, 0, 2)
    assert not chaos.fault_due(True, 3, 1) and chaos.fault_due(True, 0, 2)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """`python -m bench SUITE --quick` into a fresh folder; (exit status, its JSON record), cached."""
    leader, follower = random_weights(tmp_path_factory.mktemp("weights"))
    runs = {}

    def run(suite: str) -> tuple[int, dict]:
        if suite not in runs:
            out = tmp_path_factory.mktemp(suite)
            completed = subprocess.run(
                [sys.executable, "-m", "bench", suite, "--quick", "--out", str(out), "--leader-weights", str(leader),
                 "--follower-weights", str(follower)],
                cwd=REPO_ROOT, capture_output=True, text=True, timeout=600,
            )
            paths = list(out.glob(f"{suite}-*.json"))
            assert len(paths) == 1, completed.stdout[-3000:] + completed.stderr[-3000:]
            record = json.loads(paths[0].read_text())
            assert record["suite"] == suite and record["git_commit"] is not None
            # The exit status says what the figures say.
            assert (completed.returncode == 0) == (record["error"] is None) == (not record["result"]["checks_failed"])
            assert nodes.processes_mentioning(str(out)) == []
            runs[suite] = (completed.returncode, record)
        return runs[suite]

    return run


@pytest.mark.slow
def test_chaos_quick_injects_every_fault_kind_and_accounts_for_every_frame(quick_run):
    _, record = quick_run("chaos")
    result = record["result"]
    assert all(result["faults"][kind] >= 1 for kind in ("follower_sigkill", "follower_sigstop", "follower_restart"))
    assert result["faults"]["leader_kill_restart"] == 1 and len(result["leader_runs"]) == 2
    timeline = [entry["fault"] for entry in result["fault_timeline"]]
    assert Counter(timeline) == {kind: n for kind, n in result["faults"].items() if kind != "link_drops_counted" and n}
    assert result["leader_runs"][1]["first_scene"] == 0
    assert result["frames_flown"] == sum(run["frames"] for run in result["leader_runs"])
    assert result["leader_runs"][1]["frames"] == result["frames_planned"]
    assert result["frames_planned"] == 16


@pytest.mark.slow
def test_chaos_quick_loses_no_frame_and_crashes_no_node(quick_run):
    _, record = quick_run("chaos")
    result = record["result"]
    assert result["frames_lost"] == 0 and result["frames_fused"] == result["frames_planned"]
    assert result["restarted_leader_frames_with_results"] > 0
    assert result["node_crashes"] == 0, result["crashes"]
    assert result["processes_left_behind"] == 0 and result["mission_completed"]


@pytest.mark.slow
def test_soak_quick_samples_every_node(quick_run):
    code, record = quick_run("soak")
    result = record["result"]
    assert set(result["memory"]) == {"swarm", "leader", "follower-1", "follower-2"}
    assert all(figure["warmup_kib"] and figure["end_kib"] for figure in result["memory"].values())
    assert len(result["samples"]) >= 10 and record["plots"]
    assert code == 0 and result["frames_lost"] == 0 and result["processes_left_behind"] == 0


@pytest.mark.slow
def test_fuzz_quick_tries_every_key_kind_and_reads_the_refusals(quick_run):
    _, record = quick_run("fuzz")
    result = record["result"]
    assert all(result["inputs_tried"][kind] >= result["per_kind_target"] == 1000 for kind in KINDS)
    assert result["real_messages_seen_by_injector"].get("patch", 0) > 0
    assert "leader" in result["refusals"] and isinstance(result["refusals"]["leader"], dict)
    assert sum(result["refusals"]["leader"]["malformed"].values()) + \
        sum(result["refusals"]["leader"]["dropped"].values()) > 0


@pytest.mark.slow
def test_fuzz_quick_crashes_no_node_and_completes_the_mission(quick_run):
    _, record = quick_run("fuzz")
    result = record["result"]
    assert result["node_crashes"] == 0, result["distinct_crash_exceptions"]
    assert result["mission_completed"] and result["frames_lost"] == 0
    assert result["processes_left_behind"] == 0
