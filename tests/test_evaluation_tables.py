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
    TABLES,
    TOKEN_SCORE_TABLE,
    Row,
    SingleUavRun,
    SwarmRun,
    l_f,
    runs_of,
)
from skyseg_edge.evaluation.report import HEADERS, git_commit, json_tables, markdown_table
from skyseg_edge.evaluation.runs import InferenceLog, RunResult, leader_stream_key
from skyseg_edge.evaluation.tables import MEAN, Claim, build_tables, claims, miou_columns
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
                result.confusions[fusion] = confusion_with_miou(miou_of(run, fusion, weather))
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
    assert streams == {(True, True), (True, False), (False, True)}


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
