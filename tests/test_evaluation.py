"""The evaluation end to end: its shared runner equals InProcessSwarm, and `eval --quick` through the CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from skyseg_edge.adapt import record_ln_statistics
from skyseg_edge.config import MissionConfig
from skyseg_edge.data import FLOODNET_CLASSES
from skyseg_edge.evaluation import EvaluationSettings, build_tables, evaluate
from skyseg_edge.evaluation.matrix import BYZANTINE_TABLE, REPLACEMENT, PROBABILITY, SEGFORMER_ROLE, SwarmRun, Table
from skyseg_edge.evaluation.tables import BN_REFUSED, DROP_FUSED, DROP_HONEST_FOLLOWERS
from skyseg_edge.evaluation.runs import WeatherStream
from reference_swarm import InProcessSwarm
from skyseg_edge.models import DEFAULT_WEIGHTS, create, load_checkpoint, save_checkpoint
from skyseg_edge.pipeline import FollowerModel, LeaderModel, SelectionConfig
from skyseg_edge.world import Weather, World
from swarm_support import random_weights

pytestmark = pytest.mark.slow

TABLE_KEYS = ["overall", "adaptation", "followers", "selectors", "fusion", "weights"]
#: `--quick` also smoke-tests the tables that isolate a mechanism.
ISOLATING_TABLE_KEYS = ["mechanisms", "ln_forms", "selector_grid", "weather_switch"]
#: DESIGN section 1: per follower per frame at 600x400.
FUSION_DATA_BYTES = 1_440_000
BNSTATS_DATA_BYTES = {"L-F": 0, "L-2F": 71_488, "L-3F": 142_976}
EQUALITY_FRAMES = 2
#: `--quick` takes about a minute on 2 idle cores; the limit only catches a hang on a busy machine.
QUICK_TIMEOUT_S = 900


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> dict[str, str]:
    """Random-init checkpoints with recorded source statistics for the three roles."""
    directory = tmp_path_factory.mktemp("weights")
    leader, follower = random_weights(directory)
    segformer_follower = directory / "follower-segformer.pt"
    torch.manual_seed(1)
    model = create("segformer-b1", len(FLOODNET_CLASSES))
    images = [torch.randn(1, 3, 400, 600) for _ in range(2)]
    save_checkpoint(segformer_follower, model, class_names=FLOODNET_CLASSES,
                    norm_stats=record_ln_statistics(model, images))
    return {"leader": str(leader), "follower": str(follower), SEGFORMER_ROLE: str(segformer_follower)}


def test_shared_runs_equal_in_process_swarm_frame_for_frame(weights):
    """Runs that share captures, leader streams and fusion give InProcessSwarm's maps exactly."""
    weather = Weather("fog", 3)
    runs = {
        SwarmRun(3): frozenset({PROBABILITY, REPLACEMENT}),
        SwarmRun(1, selection=SelectionConfig(stage_weights=(0.4, 0.3, 0.2, 0.1))): frozenset({PROBABILITY}),
        SwarmRun(1, selection=SelectionConfig("random")): frozenset({PROBABILITY}),
        SwarmRun(2, adapt=False): frozenset({REPLACEMENT}),
        SwarmRun(1, follower_role=SEGFORMER_ROLE): frozenset({PROBABILITY}),
        SwarmRun(0): frozenset(),
    }
    checkpoints = {role: load_checkpoint(path) for role, path in weights.items()}
    stream = WeatherStream(World(weather=weather), checkpoints, runs, seed=0)
    assert len(stream.streams) == 3, "the adapted attention leader serves three runs"
    shared = [stream.step(frame_id) for frame_id in range(EQUALITY_FRAMES)]

    for run, fusions in runs.items():
        for fusion in sorted(fusions) or [PROBABILITY]:
            config = MissionConfig(corruption=weather.corruption, severity=weather.severity, adapt=run.adapt,
                                   selector=run.selection.selector, stage_weights=run.selection.stage_weights,
                                   fusion=fusion)
            reference = InProcessSwarm(
                World(weather=weather),
                LeaderModel(load_checkpoint(weights["leader"]), adapt=run.adapt),
                {i: FollowerModel(load_checkpoint(weights[run.follower_role]), adapt=run.adapt,
                                  bn_aggregation=run.bn_aggregation)
                 for i in range(1, run.followers + 1)},
                config,
            )
            for frame_id in range(EQUALITY_FRAMES):
                expected, ours = reference.run_frame(frame_id), shared[frame_id][run]
                where = f"{run}, {fusion}, frame {frame_id}"
                assert [(i, c.row, c.col) for i, c in expected.assignment.items()] == \
                    [(i, c.row, c.col) for i, c in ours.assignment.items()], where
                if run.followers:
                    np.testing.assert_array_equal(ours.fused[fusion].labels, expected.fused.labels, err_msg=where)
                    np.testing.assert_array_equal(ours.fused[fusion].probabilities, expected.fused.probabilities,
                                                  err_msg=where)
                else:
                    np.testing.assert_array_equal(ours.leader.coarse_labels, expected.fused.labels, err_msg=where)


#: Frames of the byzantine check: peers' statistics of frame 0 are used in frame 1.
BYZANTINE_FRAMES = 2


def test_the_gate_holds_against_extreme_and_stale_statistics_and_refuses_nothing_honest():
    """The byzantine table's rows on two clean frames with the shipped checkpoints: with the BN
    gate (a node's default) the fused map and followers 1-2 lose at most a point to extreme
    statistics; with the paper's mean alone the fused map loses over 1 (1.80 measured) and
    followers 1-2 over 10. The gate refuses follower 3's statistics: extreme ones as implausible
    in both frames, the stale replay of frame 0 in frame 1, each at both receivers; an honest
    run's it refuses none, so its maps are the ungated run's."""
    wanted = {"honest, mean", "honest, mean + gate", "extreme, mean", "extreme, mean + gate", "stale, mean + gate"}
    table = Table("byzantine", BYZANTINE_TABLE.title, tuple(r for r in BYZANTINE_TABLE.rows if r.method in wanted))
    assert len(table.rows) == len(wanted)
    checkpoints = {role: load_checkpoint(DEFAULT_WEIGHTS[role]) for role in ("leader", "follower")}
    settings = EvaluationSettings(frames=BYZANTINE_FRAMES, weathers=("clean",))
    evaluation = evaluate(settings, checkpoints, (table,), show_progress=False)
    built = build_tables((table,), evaluation.results, model_names=evaluation.model_names, setup=evaluation.setup,
                         log=evaluation.log)
    scores = {row["method"]: row for row in built["byzantine"]}
    defended, undefended = scores["extreme, mean + gate"], scores["extreme, mean"]
    assert defended[DROP_FUSED] <= 1.0 and defended[DROP_HONEST_FOLLOWERS] <= 1.0, defended
    assert undefended[DROP_FUSED] > 1.0 and undefended[DROP_HONEST_FOLLOWERS] > 10.0, undefended
    assert defended[BN_REFUSED] == 2 * BYZANTINE_FRAMES and undefended[BN_REFUSED] == 0
    assert scores["stale, mean + gate"][BN_REFUSED] == 2 * (BYZANTINE_FRAMES - 1)
    assert scores["honest, mean + gate"][BN_REFUSED] == 0
    assert scores["honest, mean + gate"]["clean"] == scores["honest, mean"]["clean"]


@pytest.fixture(scope="module")
def quick_run(weights, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "eval.json"
    completed = subprocess.run(
        [sys.executable, "-m", "skyseg_edge", "eval", "--quick", "--quiet", "--json", str(out),
         "--leader-weights", weights["leader"], "--follower-weights", weights["follower"],
         "--follower-segformer-weights", weights[SEGFORMER_ROLE]],
        capture_output=True, text=True, timeout=QUICK_TIMEOUT_S,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    return json.loads(out.read_text()), out, completed.stdout


def test_quick_eval_writes_the_six_tables_in_order_then_the_isolating_ones(quick_run):
    document, _, _ = quick_run
    assert list(document["tables"]) == TABLE_KEYS + ISOLATING_TABLE_KEYS
    for key, rows in document["tables"].items():
        assert rows, key
        for row in rows:
            assert set(row) >= {"method", "clean", "fog", "mean"}, (key, row)
            assert "snow" not in row and "frost" not in row
            for column in ("clean", "fog", "mean"):
                assert 0.0 <= row[column] <= 100.0, (key, row)
            assert row["mean"] == row["fog"], "the mean is over the corrupted columns only"
    assert [r["method"] for r in document["tables"]["selectors"]] == \
        ["Attention", "Random", "Order", "Reverse order", "Entropy", "Oracle"]
    assert [r["method"] for r in document["tables"]["fusion"]] == ["Seg_Rep", "Seg_Prob", "Hyb_Rep", "Hyb_Prob"]
    assert document["config"]["frames"] == 2 and document["config"]["weathers"] == ["clean", "fog"]
    assert document["git_commit"] is None or len(document["git_commit"]) == 40


def test_quick_eval_reports_the_papers_bytes_per_follower(quick_run):
    document, _, _ = quick_run
    followers = {row["method"]: row for row in document["tables"]["followers"]}
    assert list(followers) == ["L-F", "L-2F", "L-3F"]
    for method, row in followers.items():
        assert row["fusion_data_bytes"] == FUSION_DATA_BYTES
        assert row["bnstats_data_bytes"] == BNSTATS_DATA_BYTES[method]


def test_quick_eval_reports_tx2_latency_and_shared_rows(quick_run):
    document, _, _ = quick_run
    tables = document["tables"]
    latency = {row["method"]: row["tx2_latency_ms"] for row in tables["overall"]}
    assert latency["SkySeg L-3F"] == pytest.approx(374.333 + 172.614)
    assert latency["Leader only"] == pytest.approx(374.333)
    assert latency["SegFormer-B1 (single UAV)"] > latency["DeepLabv3+ (single UAV)"] > latency["SkySeg L-3F"]

    def row(key, method):
        return next({k: v for k, v in r.items() if k != "method"} for r in tables[key] if r["method"] == method)

    assert row("selectors", "Attention") == row("weights", "w = (0.1, 0.2, 0.3, 0.4)")
    assert row("fusion", "Hyb_Prob") == row("adaptation", "SkySeg L-3F w/ adaptation")
    assert row("ln_forms", "L-3F, LN channel (default)") == row("adaptation", "SkySeg L-3F w/ adaptation")
    assert row("selector_grid", "Random, L-F") == row("selectors", "Random")
    switch = row("weather_switch", "SkySeg L-3F w/ adaptation")
    assert {k: switch[k] for k in ("clean", "fog", "mean")} == row("adaptation", "SkySeg L-3F w/ adaptation"), \
        "with the weather from frame 0, the switch table scores the adaptation table's frames"
    assert switch["recovery:fog"] is None, "2 frames are too few to read a recovery"
    assert isinstance(switch["gain:fog"], float) and row("weather_switch", "Leader only w/o adaptation")["gain:fog"] is None


def test_quick_eval_prints_markdown_and_writes_the_figure(quick_run):
    document, out, stdout = quick_run
    for title in document["titles"].values():
        assert f"### {title}" in stdout
    assert "| Method | Clean | Fog | Mean (corrupted) | TX2 latency, modelled (ms) |" in stdout
    assert "TX2 latency: modelled, not measured" in stdout and "two TX2 calibration points" in stdout
    assert "1,440,000" in stdout and "142,976" in stdout
    assert "### Claims" in stdout
    figure = out.with_suffix(".png")
    assert figure.is_file() and figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("comparison", ["--token-scores", "--bn-aggregations"])
def test_the_comparisons_behind_a_default_refuse_the_test_split(comparison):
    completed = subprocess.run([sys.executable, "-m", "skyseg_edge", "eval", comparison, "--split", "test"],
                               capture_output=True, text=True, timeout=120)
    assert completed.returncode != 0
    assert "validation split" in completed.stderr and "Traceback" not in completed.stderr


def test_followers_without_the_exchange_adapt_as_if_each_flew_alone(weights):
    """`share_statistics=False` (the mechanisms table's local-only row): no statistics enter
    any bank, and each follower's maps are those of a team of that follower alone; with the
    exchange (the paper's) the second frame differs."""
    from skyseg_edge.pipeline import FollowerTeam

    world = World("synthetic", "test", weather=Weather("fog", 3))
    cells = world.cells(0)
    images = [{i: world.follower_image(frame, world.box_over_the_wire(frame, cells[i])) for i in (1, 2)}
              for frame in range(2)]

    def team(ids, share=True):
        return FollowerTeam({i: FollowerModel(load_checkpoint(weights["follower"])) for i in ids}, share=share)

    local, exchanged = team((1, 2), share=False), team((1, 2))
    alone = {i: team((i,)) for i in (1, 2)}
    for frame, frame_images in enumerate(images):
        outputs = local.refine(frame, frame_images)
        shared = exchanged.refine(frame, frame_images)
        for i in (1, 2):
            np.testing.assert_array_equal(outputs[i].probabilities,
                                          alone[i].refine(frame, {i: frame_images[i]})[i].probabilities)
    assert all(not bank.for_frame(2) for bank in local.banks.values())
    assert not np.array_equal(outputs[1].probabilities, shared[1].probabilities), "the exchange changes frame 1"
