"""End-to-end latency per stage on the wall clock and the device clock, per link profile.

L-3F missions (`--followers` for others) on the `tx2-maxn` device for each link profile (`ideal`,
`wifi-a2g-300m`, `wifi-a2a`; `--link` for others). Links only shape the device clock: the wall
clock is what this machine took, the device clock what a TX2 swarm on that radio would have.
Per stage: p50 / p95 over the measured frames (per-follower stages pooled over the followers).
Per critical-path part (see `missions.critical_path`): p50 / p95; the parts of one frame add up to
its e2e time. `model e2e` is `emulation.predict_frame` for the same profile and message sizes.
Each mission is flown three ways (`VARIANTS`): the paper's options, the paper's with
`--pipeline` (the leader segments the next frame while it finishes this one), and `--preset
fast` (compact results, the star BN topology, pipelined). The throughput table puts each beside
the paper's run of its mission and link: frames per second on both clocks over each mission's
whole span (warm-up frames included: the summary's `throughput`), and the e2e p50 of both. The
e2e table shows each run's floor: its leader's and its followers' inference (device p50), what
a frame takes with no transfer, selection or fusion at all.
"""

from __future__ import annotations

from pathlib import Path

from bench import missions, plots
from bench.harness import Options, markdown_table
from skyseg_edge.nodes import stages
from skyseg_edge.nodes.records import stage_statistics
from skyseg_edge.presets import FAST

NAME = "latency"
TITLE = "End-to-end latency per stage"

FRAMES, QUICK_FRAMES = 20, 3
WARMUP_FRAMES = 1
FOLLOWERS = (3,)
LINKS = ("ideal", "wifi-a2g-300m", "wifi-a2a")
#: How each mission is flown, by label: the paper's first (the others are compared with it).
VARIANTS = {"paper": {}, "pipelined": {"pipeline": True}, "fast": {"preset": FAST}}
BASE = "paper"
CLOCKS = {"wall": "wall_ms", "device": "device_ms"}


def figures(flown: missions.Flown, variant: str) -> dict:
    records = flown.measured_records
    return {
        "variant": variant,
        "throughput": flown.summary["throughput"],
        "mission": flown.mission.to_json(),
        "command": flown.command,
        "run_dir": str(flown.out_dir),
        "stages_ms": stage_statistics(records),
        "critical_path_ms": {clock: missions.path_statistics(records, key) for clock, key in CLOCKS.items()},
        "e2e_ms": {clock: [round(r["stages"]["e2e"][key], 3) for r in records] for clock, key in CLOCKS.items()},
        # The model is of one paper-format frame alone: none for the other variants.
        "model_e2e_ms": missions.predicted_e2e_ms(flown) if variant == BASE else None,
    }


def measure(options: Options) -> dict:
    frames = options.pick("frames", FRAMES, QUICK_FRAMES)
    warmup = options.pick("warmup_frames", WARMUP_FRAMES, WARMUP_FRAMES)
    runs = []
    for followers in options.pick("followers", FOLLOWERS, FOLLOWERS):
        for link in options.pick("links", LINKS, LINKS):
            for variant, changes in VARIANTS.items():
                mission = missions.Mission(followers, frames + warmup, warmup, link=link, **changes)
                runs.append(figures(missions.fly(mission, options, NAME), variant))
    return {"frames": frames, "warmup_frames": warmup, "runs": runs}


def _mission(run: dict) -> str:
    return f"{run['mission']['name']} {run['mission']['link']}"


def _label(run: dict) -> str:
    return _mission(run) + ("" if run.get("variant", BASE) == BASE else f" {run['variant']}")


def floor_ms(run: dict) -> float:
    """The run's device-clock floor: leader inference + follower inference, p50 of each."""
    statistics = run["stages_ms"]
    return statistics[stages.LEADER_INFERENCE]["device_p50"] + statistics[stages.FOLLOWER_INFERENCE]["device_p50"]


def _throughput_rows(runs: list[dict]) -> list[list[str]]:
    """One row per run that is not the paper's: its mission's paper run's and its own device
    fps, their ratio, both device e2e p50s and their ratio, both wall fps."""
    base = {_mission(run): run for run in runs if run.get("variant", BASE) == BASE}
    rows = []
    for run in runs:
        paper = base.get(_mission(run))
        if run.get("variant", BASE) == BASE or paper is None:
            continue
        off, on = paper["throughput"], run["throughput"]
        e2e_off, e2e_on = paper["stages_ms"]["e2e"]["device_p50"], run["stages_ms"]["e2e"]["device_p50"]
        rows.append([_mission(run), run["variant"], f"{off['device_fps']:.2f}", f"{on['device_fps']:.2f}",
                     f"{on['device_fps'] / off['device_fps']:.2f}x" if off["device_fps"] else "-",
                     f"{e2e_off:.1f}", f"{e2e_on:.1f}", f"{e2e_on / e2e_off:.2f}x" if e2e_off else "-",
                     f"{off['wall_fps']:.3f}", f"{on['wall_fps']:.3f}"])
    return rows


def markdown(result: dict) -> str:
    e2e_rows, path_rows = [], []
    for run in result["runs"]:
        e2e = run["stages_ms"]["e2e"]
        model = run["model_e2e_ms"]
        e2e_rows.append([_label(run), f"{e2e['p50']:.1f}", f"{e2e['p95']:.1f}", f"{e2e['device_p50']:.1f}",
                         f"{e2e['device_p95']:.1f}", f"{floor_ms(run):.1f}", "-" if model is None else f"{model:.1f}"])
        device = run["critical_path_ms"]["device"]
        path_rows.append([_label(run), *(f"{device[part]['p50']:.1f}" for part in missions.PARTS),
                          f"{device['e2e']['p50']:.1f}"])
    sections = [
        f"{result['frames']} frames per mission after {result['warmup_frames']} warm-up frame(s), device tx2-maxn.",
        markdown_table(["mission / link", "e2e wall p50 ms", "wall p95", "e2e device p50 ms", "device p95",
                        "floor ms (inference alone)", "model e2e ms"], e2e_rows),
        "Critical path on the device clock, p50 ms of each part (the parts of one frame add up to its e2e):\n\n"
        + markdown_table(["mission / link", *missions.PARTS, "e2e"], path_rows),
    ]
    if rows := _throughput_rows(result["runs"]):
        sections.append("Throughput against the paper's options, frames per second over each mission's span "
                        "(first capture to last fusion, warm-up included):\n\n"
                        + markdown_table(["mission / link", "variant", "paper device fps", "device fps", "fps ratio",
                                          "paper e2e device p50 ms", "e2e device p50 ms", "e2e ratio",
                                          "paper wall fps", "wall fps"], rows))
    for run in result["runs"]:
        rows = [[stage, f"{s['p50']:.1f}", f"{s['p95']:.1f}", f"{s['device_p50']:.1f}", f"{s['device_p95']:.1f}"]
                for stage, s in run["stages_ms"].items()]
        sections.append(f"Stages, {_label(run)}:\n\n"
                        + markdown_table(["stage", "wall p50 ms", "wall p95 ms", "device p50 ms", "device p95 ms"],
                                         rows))
    return "\n\n".join(sections)


def draw(result: dict, prefix: Path) -> list[Path]:
    runs = result["runs"]
    paths = [
        plots.cdf_chart(prefix.with_name(f"{prefix.name}-cdf-device.png"), "end-to-end frame latency, device clock",
                        "device ms", {_label(run): run["e2e_ms"]["device"] for run in runs}),
        plots.cdf_chart(prefix.with_name(f"{prefix.name}-cdf-wall.png"), "end-to-end frame latency, wall clock",
                        "wall ms", {_label(run): run["e2e_ms"]["wall"] for run in runs}),
    ]
    for clock in CLOCKS:
        parts = {part: [max(0.0, run["critical_path_ms"][clock][part]["p50"]) for run in runs]
                 for part in missions.PARTS}
        paths.append(plots.stacked_bars(prefix.with_name(f"{prefix.name}-stages-{clock}.png"),
                                        f"critical path per stage (p50), {clock} clock", f"{clock} ms",
                                        [_label(run) for run in runs], parts))
    return paths
