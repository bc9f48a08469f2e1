"""The bench harness: its helpers, and a smoke run of the suites with exact byte figures.

The smoke runs check the files a suite writes and the figures that must be exact (bytes), never
timings. `python -m bench all --quick` takes about 5 minutes on 2 cores, so CI runs `volume
--quick` (the paper's byte figures), a tiny `scaling` (2 and 5 followers, the 3x3 grid) and
`transport --quick`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import types
from pathlib import Path

import cv2
import pytest

from bench import calibration, harness, missions, plots, team_size, volume
from bench.__main__ import follower_counts
from bench.harness import FigureMismatch, Options, markdown_table
from skyseg_edge.nodes.stages import FOLLOWER_PATH
from swarm_support import random_weights

REPO_ROOT = Path(__file__).resolve().parents[1]


def _record(paths: dict[str, float], leader: dict[str, float]) -> dict:
    """A frame record with the given follower path stages and leader stages (wall = device)."""
    stages = {name: {"wall_ms": ms, "device_ms": ms, "overrun": False} for name, ms in leader.items()}
    for follower, ms in paths.items():
        for stage in FOLLOWER_PATH:
            stages[f"{stage}/{follower}"] = {"wall_ms": ms / len(FOLLOWER_PATH), "device_ms": 0.0, "overrun": True}
    return {"frame": 0, "stages": stages}


def test_critical_path_parts_add_up_to_e2e_and_take_the_longest_follower():
    leader = {"leader_capture": 5.0, "leader_inference": 300.0, "upsample": 40.0, "selection": 4.0,
              "request_send": 1.0, "result_wait": 260.0, "fusion": 6.0, "e2e": 620.0}
    record = _record({"follower-1": 200.0, "follower-2": 250.0}, leader)
    path = missions.critical_path(record, "wall_ms")
    assert path["last_follower"] == "follower-2"
    assert sum(path[part] for part in missions.PARTS) == pytest.approx(path["e2e"])
    assert path["waiting"] == pytest.approx(11.0)
    assert path["other"] == pytest.approx(620.0 - 616.0)
    assert path["leader_inference"] == pytest.approx(340.0)


def test_a_pipelined_frames_wait_for_the_previous_frame_is_a_part_and_the_parts_still_add_up():
    # The forward pass was done 30 ms before the leader had fused the previous frame.
    leader = {"leader_capture": 0.0, "leader_inference": 374.0, "upsample": 0.0, "previous_frame": 30.0,
              "selection": 5.0, "request_send": 1.0, "result_wait": 251.0, "fusion": 6.0, "e2e": 670.0}
    path = missions.critical_path(_record({"follower-1": 250.0}, leader), "wall_ms")
    assert sum(path[part] for part in missions.PARTS) == pytest.approx(path["e2e"])
    assert path["previous_frame"] == pytest.approx(30.0)
    assert path["waiting"] == pytest.approx(1.0 + 251.0 - 250.0)
    assert path["other"] == pytest.approx(670.0 - 30.0 - 374.0 - 5.0 - 1.0 - 251.0 - 6.0)


def test_latency_puts_each_variant_beside_the_paper_run_of_its_mission():
    from bench import latency

    def run(variant: str, device_fps: float, e2e_p50: float, link: str = "ideal") -> dict:
        return {"mission": {"name": "L-3F", "link": link}, "variant": variant,
                "throughput": {"device_fps": device_fps, "wall_fps": device_fps / 4},
                "stages_ms": {"e2e": {"device_p50": e2e_p50}, "leader_inference": {"device_p50": 374.3},
                              "follower_inference": {"device_p50": 172.6}}}

    runs = [run("paper", 1.6, 600.0), run("pipelined", 2.4, 630.0), run("paper", 0.5, 2000.0, "wifi-a2a"),
            run("fast", 1.6, 620.0, "wifi-a2a")]
    assert latency._throughput_rows(runs) == [
        ["L-3F ideal", "pipelined", "1.60", "2.40", "1.50x", "600.0", "630.0", "1.05x", "0.400", "0.600"],
        ["L-3F wifi-a2a", "fast", "0.50", "1.60", "3.20x", "2000.0", "620.0", "0.31x", "0.125", "0.400"]]
    assert latency._label(runs[1]) == "L-3F ideal pipelined" and latency._label(runs[0]) == "L-3F ideal"
    assert latency.floor_ms(runs[3]) == pytest.approx(546.9)


def test_follower_counts_and_grids():
    assert follower_counts("1,3,5") == (1, 3, 5)
    assert follower_counts("1-3,5") == (1, 2, 3, 5)
    for bad in ("0", "9", "x", "1-"):
        with pytest.raises(argparse.ArgumentTypeError):
            follower_counts(bad)
    assert [missions.grid_for(n) for n in (1, 4, 5, 8)] == [(2, 2), (2, 2), (3, 3), (3, 3)]
    assert [missions.mission_name(n) for n in (1, 3)] == ["L-F", "L-3F"]


def _flown(mission: missions.Mission, bnstats_bytes_per_peer: int) -> missions.Flown:
    """What a mission would report, with BN stats of the given size (sent to each peer, or once to
    the leader in the star)."""
    n, frames = mission.followers, mission.frames
    height, width = missions.CAMERAS[mission.camera]
    result_bytes = height * width * 6 if mission.option("wire") == "paper" else 45_000
    star = mission.option("bn_topology") == "star"
    bn_messages = (n if star and n > 1 else 0) if star else n * (n - 1)

    def tally(messages: int, data: int) -> dict:
        return {"messages": messages, "data_bytes": data, "payload_bytes": data + 300 * messages}

    by_type = {"patch_request": tally(n * frames, 0), "result": tally(n * frames, n * frames * result_bytes),
               "bnstats": tally(bn_messages * frames, bn_messages * frames * bnstats_bytes_per_peer),
               "bnaggregate": tally(bn_messages * frames if star else 0,
                                    bn_messages * frames * bnstats_bytes_per_peer if star else 0),
               "bncall": tally(bn_messages * frames if star else 0, 0)}
    summary = {"bytes": by_type, "bytes_per_follower_per_frame": {
        "result": result_bytes, "bnstats": bn_messages * bnstats_bytes_per_peer // n,
        "bnaggregate": bn_messages * bnstats_bytes_per_peer // n if star else 0}}
    per_frame = {"result": tally(n, n * result_bytes)}
    report = {"sent": {"by_link": {"leader->follower-1": tally(frames, 0)},
                       "by_frame": {str(f): per_frame for f in range(frames)}}}
    return missions.Flown(mission, Path("run"), [], summary, [], {"leader": report}, 1.0)


def test_volume_fails_loudly_on_a_wrong_figure(monkeypatch):
    monkeypatch.setattr(volume, "codec_timing", lambda options: {})
    monkeypatch.setattr(missions, "fly", lambda mission, options, suite: _flown(mission, 71_488))
    assert volume.measure(Options(quick=True))["all_checks_ok"]
    monkeypatch.setattr(missions, "fly", lambda mission, options, suite: _flown(mission, 71_000))
    with pytest.raises(FigureMismatch, match="BN-stat data bytes per follower per frame 71,000 != 71,488"):
        volume.measure(Options(quick=True))
    assert volume.expected_bytes_per_follower("floodnet", 3) == ((720_000, 142_976), "paper")
    assert volume.expected_bytes_per_follower("sdd", 5) == ((1_440_000, 4 * 71_488), "formula")
    monkeypatch.setattr(missions, "fly", lambda mission, options, suite: _flown(
        mission, 71_488) if mission.preset == "paper" else _compact_flown(mission))
    with pytest.raises(FigureMismatch, match="compact fusion data bytes per follower per frame .* 120,000 != 100,000"):
        volume.measure(Options(quick=True))


def _compact_flown(mission: missions.Mission) -> missions.Flown:
    """A `--preset fast` mission whose results are over the target."""
    flown = _flown(mission, 71_488)
    flown.summary["bytes_per_follower_per_frame"]["result"] = 120_000
    return flown


def test_plots_write_pngs_and_svgs(tmp_path):
    paths = [
        plots.line_chart(tmp_path / "line.png", "t", "x", "y", {"a": ([1, 2, 3], [1.0, 4.0, 2.0])}),
        plots.cdf_chart(tmp_path / "cdf.png", "t", "ms", {"a": [3.0, 1.0, 2.0], "b": [5.0, 6.0]}),
        plots.stacked_bars(tmp_path / "bars.png", "t", "ms", ["p", "q"], {"x": [1.0, 2.0], "y": [3.0, 0.0]}),
    ]
    for path in paths:
        image = cv2.imread(str(path))
        assert image is not None and image.shape[0] == plots.HEIGHT_PX and image.min() < 255
        svg = path.with_suffix(".svg").read_text()
        assert svg.lstrip().startswith("<?xml") and "<svg" in svg and "t</" not in svg[:0]
    assert "4" in (tmp_path / "bars.svg").read_text(), "the bars' totals are written"


def test_without_matplotlib_a_suite_keeps_its_figures_and_says_why_no_charts(tmp_path, monkeypatch, capsys):
    def no_charts(*_args):
        raise plots.ChartsUnavailable("charts need matplotlib: pip install -e '.[plots]'")

    monkeypatch.setattr(plots, "_pyplot", no_charts)
    suite = types.SimpleNamespace(
        NAME="tiny", TITLE="a tiny suite", measure=lambda options: {"figure": 7},
        draw=lambda result, prefix: [plots.line_chart(prefix.with_name("tiny-line.png"), "t", "x", "y",
                                                      {"a": ([1], [1.0])})],
        markdown=lambda result: f"figure {result['figure']}")
    record, text = harness.run_suite(suite, harness.Options(out_dir=tmp_path))
    assert record["result"] == {"figure": 7} and record["plots"] == [] and "figure 7" in text
    assert "no charts (charts need matplotlib" in capsys.readouterr().err


def test_markdown_table():
    assert markdown_table(["a", "b"], [[1, 2]]) == "| a | b |\n| --- | ---: |\n| 1 | 2 |"


def test_team_size_flies_every_team_adapted_and_not_and_puts_the_two_side_by_side():
    table = team_size.team_table()
    runs = [row.run for row in table.rows]
    assert len(set(runs)) == len(runs) == 2 * (1 + len(team_size.SELECTORS) * team_size.MAX_FOLLOWERS)
    for adapt in (True, False):
        teams = {(run.selection.selector, run.followers) for run in runs if run.adapt == adapt and run.followers}
        assert teams == {(s, n) for s in team_size.SELECTORS for n in range(1, team_size.MAX_FOLLOWERS + 1)}
        assert sum(run.adapt == adapt and run.followers == 0 for run in runs) == 1
    assert {row.fusion for row in table.rows if row.run.followers} == {"probability"}

    def row(selection, followers, adapt, miou, background):
        return {"selection": selection, "followers": followers, "adapt": adapt, "miou": miou,
                "iou": {"background": background, "tree": 80.0, "grass": 85.0}}

    text = team_size.markdown({"rows": [row("", 0, True, 75.5, 87.0), row("oracle", 2, True, 81.25, 84.5),
                                        row("", 0, False, 75.75, 87.5), row("oracle", 2, False, 82.5, 89.0)]})
    assert text.splitlines()[2:] == ["| leader only | 75.50 | 75.75 | -0.25 | 87.00 / 87.50 | 80.00 / 80.00 | 85.00 / 85.00 |",
                                     "| oracle L-2F | 81.25 | 82.50 | -1.25 | 84.50 / 89.00 | 80.00 / 80.00 | 85.00 / 85.00 |"]


def test_calibration_sets_the_device_model_against_every_paper_figure():
    result = calibration.measure(Options())
    assert len(result["figures"]) == 8 and sum(figure["calibrates"] for figure in result["figures"]) == 2
    assert "| SDD single UAV, SegFormer-B1 1200x800 | validates | 152.50 | 1980.0 | 2054.3 | +3.8% |" in (
        calibration.markdown(json.loads(json.dumps(result))))


# -- smoke runs of the real swarm --------------------------------------------------------------------


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    """Runs `python -m bench SUITE ARGS` into a fresh results folder; (its JSON record, the folder)."""
    leader, follower = random_weights(tmp_path_factory.mktemp("weights"))

    def run(suite: str, *args: str) -> tuple[dict, Path]:
        out = tmp_path_factory.mktemp(suite)
        completed = subprocess.run(
            [sys.executable, "-m", "bench", suite, "--out", str(out), "--leader-weights", str(leader),
             "--follower-weights", str(follower), *args],
            cwd=REPO_ROOT, capture_output=True, text=True, timeout=600,
        )
        assert completed.returncode == 0, completed.stdout[-3000:] + completed.stderr[-3000:]
        (path,) = out.glob(f"{suite}-*.json")
        record = json.loads(path.read_text())
        for plot in record["plots"]:
            assert (out / plot).stat().st_size > 0
        assert record["machine"]["cores"] >= 1 and record["machine"]["eclipse_zenoh"]
        assert record["error"] is None and record["suite"] == suite
        return record, out

    return run


@pytest.mark.slow
def test_volume_reproduces_the_papers_byte_figures(bench_run):
    record, _ = bench_run("volume", "--quick")
    settings = {(s["mission"]["camera"], s["mission"]["followers"]): s for s in record["result"]["settings"]}
    assert set(settings) == set(volume.PAPER_BYTES_PER_FOLLOWER)
    for key, (result_bytes, bnstats_bytes) in volume.PAPER_BYTES_PER_FOLLOWER.items():
        per_follower = settings[key]["per_follower_per_frame"]
        assert (per_follower["result_data_bytes"], per_follower["bnstats_data_bytes"]) == (result_bytes, bnstats_bytes)
        assert all(check["ok"] for check in settings[key]["checks"])
        assert settings[key]["by_type"]["result"]["header_overhead_pct"] < 0.1
    fast = settings["sdd", 3]["fast"]
    assert fast["mission"]["preset"] == "fast" and fast["mission"]["bn_topology"] == "star"
    assert fast["per_follower_per_frame"]["result_data_bytes"] <= 100_000
    assert fast["per_follower_per_frame"]["bnstats_data_bytes"] == 71_488
    assert fast["per_follower_per_frame"]["bnaggregate_data_bytes"] == 71_488
    assert record["result"]["all_checks_ok"]
    assert len(record["plots"]) == 1


@pytest.mark.slow
def test_scaling_grows_the_all_to_all_bn_exchange_with_the_followers_and_the_star_not(bench_run):
    record, _ = bench_run("scaling", "--quick", "--followers", "2,5", "--frames", "1", "--warmup-frames", "0",
                          "--link", "ideal")
    runs = {(run["mission"]["bn_topology"], run["mission"]["followers"]): run for run in record["result"]["runs"]}
    assert set(runs) == {("all-to-all", 2), ("all-to-all", 5), ("star", 2), ("star", 5)}
    assert runs["all-to-all", 2]["bnstats_data_bytes_per_follower"] == 71_488
    assert runs["all-to-all", 5]["bnstats_data_bytes_per_follower"] == 4 * 71_488
    assert runs["all-to-all", 5]["mission"]["grid"] == [3, 3]
    for followers in (2, 5):
        star = runs["star", followers]
        assert star["bnstats_data_bytes_per_follower"] == star["bnaggregate_data_bytes_per_follower"] == 71_488
    # The swarm's BN payload per frame: 2N payloads in the star, N (N - 1) in all-to-all.
    payload = {key: run["bn_payload_bytes_per_frame"] for key, run in runs.items()}
    assert payload["star", 5] / payload["star", 2] == pytest.approx(10 / 4, rel=1e-3)
    assert payload["all-to-all", 5] / payload["all-to-all", 2] == pytest.approx(20 / 2, rel=1e-3)
    assert all(run["result_data_bytes_per_follower"] == 1_440_000 for run in runs.values())
    assert len(record["plots"]) == 2


@pytest.mark.slow
def test_compression_counts_the_kernels_bytes_of_each_wire_with_and_without_zenohs_compression(bench_run):
    record, _ = bench_run("compression", "--quick")
    rows = {(row["wire"], row["transport_compression"]): row["loopback_bytes_per_result"]
            for row in record["result"]["rows"]}
    assert set(rows) == {("paper", False), ("paper", True), ("compact", False), ("compact", True)}
    assert rows["paper", False] > 1_440_000, "the payload and Zenoh's and TCP's framing"
    assert rows["paper", True] < 0.9 * rows["paper", False]
    assert rows["compact", False] < 0.1 * rows["paper", False]
    assert rows["compact", True] == pytest.approx(rows["compact", False], rel=0.02)


@pytest.mark.slow
def test_transport_compares_zenoh_with_tcp(bench_run):
    record, _ = bench_run("transport", "--quick")
    rows = record["result"]["transports"]
    assert [row["payload_bytes"] for row in rows] == [100, 71_488, 1_440_000]
    assert all({"zenoh", "tcp", "zenoh_over_tcp"} <= set(row) for row in rows)
    assert record["result"]["result"]["payload_bytes"] > 1_440_000
    secure = record["result"]["result_tls"]
    assert secure["count"] == record["result"]["result"]["count"] and secure["payload_bytes"] > 1_440_000
    assert record["result"]["tls_over_plain_p50"] > 0


@pytest.mark.slow
def test_algorithms_times_every_token_score_and_both_fusions(bench_run):
    from skyseg_edge.selection import TOKEN_SCORES

    record, _ = bench_run("algorithms", "--quick")
    result = record["result"]
    assert set(result["threads"]) == {"1", "2"}
    expected = {f"selection_{score}_ms" for score in TOKEN_SCORES} | {"fusion_replacement_ms", "fusion_probability_ms"}
    for row in result["threads"].values():
        assert set(row) == expected and all(value > 0 for value in row.values())
