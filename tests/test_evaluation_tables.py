"""The evaluation's run matrix, tables, claims, report and figure, on made-up scores (no models)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from skyseg_edge.data import CameraSetup
from skyseg_edge.evaluation.byzantine import ATTACKS, byzantine_statistics
from skyseg_edge.evaluation.figure import bar_panel, table_panel, write_figure
from skyseg_edge.evaluation.matrix import (
    LEADER_ONLY,
    PROBABILITY,
    REPLACEMENT,
    SINGLE_UAV_DEEPLAB,
    SINGLE_UAV_SEGFORMER,
    SKYSEG_L3F,
    LN_FORMS_TABLE,
    LN_OFF,
    QUICK_TABLES,
    SELECTOR_GRID_TABLE,
    TABLES,
    TOKEN_SCORE_TABLE,
    WEATHER_SWITCH_TABLE,
    Row,
    SingleUavRun,
    SwarmRun,
    l_f,
    runs_of,
)
from skyseg_edge.evaluation.report import HEADERS, git_commit, json_tables, markdown_table
from skyseg_edge.evaluation.runs import InferenceLog, RunResult, leader_stream_key
from skyseg_edge.evaluation.tables import (
    FINAL_GAIN,
    MEAN,
    RECOVERY,
    Claim,
    build_tables,
    claims,
    miou_columns,
    recovery_frames,
)
from skyseg_edge.pipeline import SelectionConfig
from skyseg_edge.selection import TOKEN_SCORES

NUM_CLASSES = 3
MODEL_NAMES = {"leader": "segformer-b1", "follower": "deeplabv3plus-mobilenetv2", "follower-segformer": "segformer-b1"}


def confusion_with_miou(fraction: float) -> np.ndarray:
    """A confusion matrix whose every class has IoU `fraction` (so its mIoU is `fraction`)."""
    right = round(1000 * fraction)
    matrix = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    for c in range(NUM_CLASSES):
        matrix[c, c] = right
        matrix[c, (c + 1) % NUM_CLASSES] = (1000 - right) // 2
    return matrix


def fake_results(weathers, miou_of) -> dict:
    """Per weather, a RunResult for every run of the tables with mIoU miou_of(run, fusion, weather)."""
    results = {}
    for weather in weathers:
        results[weather] = {}
        for run, fusions in runs_of(TABLES).items():
            result = RunResult(NUM_CLASSES, frames=1)
            for fusion in fusions or {None}:
                result.frame_confusions[fusion] = [confusion_with_miou(miou_of(run, fusion, weather))]
            if isinstance(run, SwarmRun) and run.followers:
                result.refinements = run.followers
                result.fusion_data_bytes = run.followers * 1_440_000
                result.bnstats_data_bytes = run.followers * 71_488 * (run.followers - 1)
            results[weather][run] = result
    return results


def test_confusion_helper_gives_the_asked_miou():
    from skyseg_edge.metrics import mean_iou

    assert mean_iou(confusion_with_miou(0.5)) == pytest.approx(0.5, abs=1e-3)


def test_the_matrix_flies_each_configuration_once():
    runs = runs_of(TABLES)
    # The paper's weights at L-F are the selectors' attention row and the followers' L-F row.
    assert l_f() == l_f(SelectionConfig(stage_weights=(0.1, 0.2, 0.3, 0.4)))
    assert runs[SKYSEG_L3F] == {PROBABILITY, REPLACEMENT}, "Hyb_Rep and Hyb_Prob fuse one run both ways"
    assert runs[LEADER_ONLY] == frozenset() and runs[SINGLE_UAV_SEGFORMER] == frozenset()
    rows = sum(len(table.rows) for table in TABLES)
    assert (rows, len(runs)) == (24, 16)
    streams = {leader_stream_key(run) for run in runs if isinstance(run, SwarmRun)}
    assert streams == {("channel", True), ("channel", False), ("off", True)}


def test_tables_keys_and_rows_follow_the_paper():
    assert [table.key for table in TABLES] == ["overall", "adaptation", "followers", "selectors", "fusion", "weights"]
    selectors = next(t for t in TABLES if t.key == "selectors")
    assert [row.run.selection.selector for row in selectors.rows] == \
        ["attention", "random", "order", "reverse", "entropy", "oracle"]
    assert all(row.run.followers == 1 for row in selectors.rows)
    weights = next(t for t in TABLES if t.key == "weights")
    assert [row.run.selection.stage_weights for row in weights.rows] == \
        [(0.1, 0.2, 0.3, 0.4), (0.25, 0.25, 0.25, 0.25), (0.4, 0.3, 0.2, 0.1)]
    assert all(row.run.followers == 1 for row in weights.rows)
    fusion = next(t for t in TABLES if t.key == "fusion")
    assert [(row.run.followers, row.run.follower_role, row.fusion) for row in fusion.rows] == [
        (3, "follower-segformer", REPLACEMENT), (3, "follower-segformer", PROBABILITY),
        (3, "follower", REPLACEMENT), (3, "follower", PROBABILITY)]
    assert [row.run.selection.token_score for row in TOKEN_SCORE_TABLE.rows] == list(TOKEN_SCORES)


def test_a_row_names_a_fusion_exactly_when_followers_refine():
    with pytest.raises(ValueError):
        Row("no fusion", SKYSEG_L3F)
    with pytest.raises(ValueError):
        Row("fusion without refinements", SingleUavRun("follower"), PROBABILITY)


def test_mean_is_over_the_corrupted_columns_present():
    row = next(r for t in TABLES for r in t.rows if r.method == "SkySeg L-3F")
    scores = {"clean": 0.6, "snow": 0.2, "fog": 0.4}
    results = fake_results(scores, lambda run, fusion, weather: scores[weather])
    values = miou_columns(row, results)
    assert list(values) == ["clean", "snow", "fog", MEAN]
    assert values["clean"] == pytest.approx(60, abs=0.1)
    assert values[MEAN] == pytest.approx(30, abs=0.1)
    assert math.isnan(miou_columns(row, fake_results(["clean"], lambda *_: 0.5))[MEAN])


def test_tables_add_latency_and_bytes_per_follower():
    results = fake_results(["clean", "fog"], lambda *_: 0.5)
    tables = build_tables(TABLES, results, model_names=MODEL_NAMES, setup=CameraSetup(), log=InferenceLog())
    assert list(tables) == [t.key for t in TABLES]
    latency = {row["method"]: row["tx2_latency_ms"] for row in tables["overall"]}
    assert latency["SkySeg L-3F"] == pytest.approx(546.947)
    assert latency["Leader only"] == pytest.approx(374.333)
    assert latency["SegFormer-B1 (single UAV)"] > 1500 and latency["DeepLabv3+ (single UAV)"] > 546.947
    followers = json_tables(tables)["followers"]
    assert [(r["fusion_data_bytes"], r["bnstats_data_bytes"]) for r in followers] == \
        [(1_440_000, 0), (1_440_000, 71_488), (1_440_000, 142_976)]


def _scores(overrides):
    def miou_of(run, fusion, weather):
        return overrides.get((run, weather), 0.3)
    return miou_of


def test_claims_hold_when_the_tables_show_them():
    without_tta = SwarmRun(followers=3, adapt=False)
    random_l_f = l_f(SelectionConfig("random"))
    good = _scores({(SKYSEG_L3F, "clean"): 0.6, (SKYSEG_L3F, "fog"): 0.5, (without_tta, "fog"): 0.4,
                    (SINGLE_UAV_DEEPLAB, "clean"): 0.5, (random_l_f, "clean"): 0.3})
    tables = build_tables(TABLES, fake_results(["clean", "fog"], good), model_names=MODEL_NAMES,
                          setup=CameraSetup(), log=InferenceLog())
    found = {c.statement: c for c in claims(tables)}
    assert len(found) == 6 and all(c.holds for c in found.values())
    assert found["SkySeg L-3F above the best single-UAV baseline (clean)"].delta == pytest.approx(10, abs=0.2)
    assert found["SkySeg L-3F above the best single-UAV baseline (clean)"].paper_delta == 5.91
    floodnet = {c.statement: c.paper_delta for c in claims(tables, protocol="floodnet")}
    assert floodnet["SkySeg L-3F above the best single-UAV baseline (clean)"] == 3.31
    assert floodnet["SkySeg L-3F above the best single-UAV baseline (corrupted mean)"] == 6.45
    assert floodnet["Adaptation raises SkySeg L-3F's corrupted mean"] is None, "the paper gives none for FloodNet"

    bad = _scores({(LEADER_ONLY, "clean"): 0.7})
    tables = build_tables(TABLES, fake_results(["clean"], bad), model_names=MODEL_NAMES, setup=CameraSetup(),
                          log=InferenceLog())
    found = {c.statement: c for c in claims(tables)}
    assert len(found) == 3, "without a corrupted column the corrupted claims are left out"
    assert not found["SkySeg L-3F above leader only (clean)"].holds
    assert found["Attention selection at least as good as random at L-F (clean)"].holds, "a tie is enough"


def test_claim_without_tie_needs_a_gain():
    assert not Claim("x", 0.0).holds and Claim("x", 0.0, allow_tie=True).holds and Claim("x", 0.1).holds


def test_json_rounds_percentages_and_writes_nan_as_null():
    rows = json_tables({"overall": [{"method": "m", "clean": 12.3456, MEAN: math.nan, "tx2_latency_ms": 546.9471}]})
    assert rows == {"overall": [{"method": "m", "clean": 12.35, MEAN: None, "tx2_latency_ms": 546.947}]}


def test_markdown_table_has_a_title_header_and_a_row_each():
    text = markdown_table("Title", [{"method": "A", "clean": 1.0, "fusion_data_bytes": 1_440_000.0},
                                    {"method": "B", "clean": 2.5, "fusion_data_bytes": 0.0}])
    assert text.splitlines() == ["### Title", "", "| Method | Clean | Fusion data (B) |", "| --- | ---: | ---: |",
                                 "| A | 1.00 | 1,440,000 |", "| B | 2.50 | 0 |"]


def test_figure_is_one_png_with_a_panel_per_table(tmp_path):
    rows = [{"method": "A", "clean": 40.0, MEAN: math.nan}, {"method": "B", "clean": 55.5, MEAN: 20.0}]
    panel = table_panel("t", rows, ["clean", MEAN], HEADERS)
    assert panel.shape == (440, 1200, 3) and panel.dtype == np.uint8
    assert (panel != 255).any()
    path = write_figure(tmp_path / "eval.png", [panel, bar_panel("u", ["g"], [("s", [1.0])])])
    assert cv2.imread(str(path)).shape == (880, 1200, 3)


def test_git_commit_is_a_hash_or_none():
    commit = git_commit()
    assert commit is None or (len(commit) == 40 and int(commit, 16) >= 0)


def test_each_frame_and_weather_costs_the_forward_passes_docs_evaluation_counts():
    runs = runs_of(TABLES)
    swarm_runs = [run for run in runs if isinstance(run, SwarmRun)]
    follower_passes = {role: sum(run.followers for run in swarm_runs if run.follower_role == role)
                       for role in ("follower", "follower-segformer")}
    assert follower_passes == {"follower": 16, "follower-segformer": 3}
    assert len({leader_stream_key(run) for run in swarm_runs}) == 3
    assert sorted(run.role for run in runs if isinstance(run, SingleUavRun)) == ["follower", "follower-segformer"]
    assert 3 + sum(follower_passes.values()) + 2 == 24  # the "x 24" of the page's sizes table


def test_a_byzantine_follower_shares_valid_payloads_wrong_in_three_ways():
    from skyseg_edge.pipeline import BnStatistics

    measured = [BnStatistics(np.array([0.5, -2.0], np.float16), np.array([1.0, 3.0], np.float16), "f")
                for _ in range(2)]
    measured[1] = BnStatistics(np.array([0.7, -1.0], np.float16), np.array([2.0, 4.0], np.float16), "f")
    extreme = byzantine_statistics("extreme")(measured[0])
    assert np.all(np.isfinite(extreme.means)) and extreme.means.dtype == np.float16
    assert np.all(extreme.means == np.finfo(np.float16).max) and np.all(extreme.variances == np.finfo(np.float16).max)
    flipped = byzantine_statistics("sign-flip")(measured[0])
    assert np.array_equal(flipped.means, -measured[0].means) and np.array_equal(flipped.variances, measured[0].variances)
    stale = byzantine_statistics("stale")
    assert all(stale(m) is measured[0] for m in measured), "the first statistics, every frame"
    assert all(byzantine_statistics(a)(measured[0]).fingerprint == "f" for a in ATTACKS)
    with pytest.raises(ValueError, match="extreme, sign-flip, stale"):
        byzantine_statistics("noise")


def test_recovery_is_the_first_window_of_frames_at_half_the_final_gain():
    """Final gain: the mean of the last 4 gains (4.0); the first 3-frame window whose mean reaches
    2.0 starts at frame 4 (0, 2, 4), 1-based from the onset. A single frame at half (frame 5) or a
    0-based count (3) is wrong."""
    assert recovery_frames([0, 0, 0, 0, 2, 4, 4, 4, 4]) == 4
    assert recovery_frames([3, 3, 3, 3]) == 1
    assert recovery_frames([1, 0, -1, -2, -1, 0]) is None, "no final gain: nothing to recover"
    with pytest.raises(ValueError, match="at least 4 frames"):
        recovery_frames([1, 2, 3])


def test_the_weather_switch_scores_only_frames_from_the_onset_and_finds_each_rows_recovery():
    """Two clear frames (50% both ways), then fog: unadapted stays at 20%, adapted climbs to 40%;
    the table's fog column averages the fog frames only, the adapted row's gain is 20 points and
    its recovery frame the first window at 10."""
    onset, fog_frames = 2, [0.20, 0.25, 0.30, 0.40, 0.40, 0.40, 0.40]
    results = {"fog": {}}
    for run in {row.run for row in WEATHER_SWITCH_TABLE.rows}:
        result = RunResult(NUM_CLASSES)
        fusion = PROBABILITY if run.followers else None
        per_frame = [0.5, 0.5] + (fog_frames if run.adapt else [0.20] * len(fog_frames))
        result.frame_confusions[fusion] = [confusion_with_miou(m) for m in per_frame]
        results["fog"][run] = result
    rows = build_tables((WEATHER_SWITCH_TABLE,), results, model_names=MODEL_NAMES, setup=CameraSetup(),
                        log=InferenceLog(), onset=onset)["weather_switch"]
    adapted, unadapted = rows[0], rows[1]
    assert adapted["fog"] == pytest.approx(100 * np.mean(fog_frames), abs=0.2)
    assert unadapted["fog"] == pytest.approx(20.0, abs=0.2)
    assert adapted[f"{FINAL_GAIN}fog"] == pytest.approx(20.0, abs=0.2)
    assert adapted[f"{RECOVERY}fog"] == 2  # windows from the onset: (0, 5, 10) -> 5, (5, 10, 20) -> 11.7
    assert math.isnan(unadapted[f"{RECOVERY}fog"]) and math.isnan(unadapted[f"{FINAL_GAIN}fog"])
    assert json_tables({"weather_switch": rows})["weather_switch"][0][f"{RECOVERY}fog"] == 2
    assert HEADERS[f"{RECOVERY}fog"] == "Fog: frames to half the gain"


def test_the_isolating_tables_vary_one_thing_each():
    ln_runs = [row.run for row in LN_FORMS_TABLE.rows]
    assert [(run.followers, run.ln_form) for run in ln_runs] == \
        [(0, form) for form in (LN_OFF, "channel", "scalar", "scalar-norm")] + [(3, LN_OFF), (3, "channel")]
    assert all(run.adapt for run in ln_runs), "the followers adapt in every row; only the leader's LN varies"
    assert not SwarmRun(3, ln_form=LN_OFF).leader_adapts and SwarmRun(3).leader_adapts
    assert [(row.run.followers, row.run.selection.selector) for row in SELECTOR_GRID_TABLE.rows] == \
        [(f, s) for f in (1, 3) for s in ("attention", "random", "entropy", "oracle")]
    assert [table.key for table in QUICK_TABLES] == [t.key for t in TABLES] + \
        ["mechanisms", "ln_forms", "selector_grid", "weather_switch"]
    assert {leader_stream_key(run) for run in ln_runs} == {(form, True) for form in (LN_OFF, "channel", "scalar",
                                                                                       "scalar-norm")}


def _eval_settings(*argv):
    import argparse

    from skyseg_edge.commands import eval as eval_command

    parser = argparse.ArgumentParser()
    eval_command.add_arguments(parser)
    return eval_command.evaluation_settings(parser.parse_args(list(argv)))


def test_the_protocols_are_the_papers_and_the_weather_switch_sets_in_after_a_quarter():
    sdd, floodnet = _eval_settings(), _eval_settings("--protocol", "floodnet")
    assert (sdd.camera, sdd.severity, floodnet.camera, floodnet.severity) == ("sdd", 5, "floodnet", 3)
    assert _eval_settings("--protocol", "floodnet", "--severity", "5").severity == 5
    switch = _eval_settings("--weather-switch")
    assert (switch.frames, switch.onset) == (32, 8)
    assert _eval_settings("--weather-switch", "--frames", "12", "--onset", "2").onset == 2
    assert _eval_settings("--grid", "3x3", "--gradient").grid == (3, 3)
    with pytest.raises(SystemExit, match="at least 4 frames after the onset"):
        _eval_settings("--weather-switch", "--frames", "10", "--onset", "7")


def test_the_evaluations_world_carries_the_onset_and_the_gradient(tmp_path):
    from skyseg_edge.evaluation import EvaluationSettings
    from skyseg_edge.world import Weather

    settings = EvaluationSettings(frames=8, severity=3, onset=2, gradient=True, camera="floodnet", grid=(3, 3))
    world = settings.world("fog", str(tmp_path))
    assert world.weather == Weather("fog", 3, onset_scene=2, gradient=True)
    assert (world.setup.leader_hw, world.setup.grid) == ((300, 400), (3, 3))
