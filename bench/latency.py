"""End-to-end latency per stage on the wall clock and the device clock, per link profile.

L-3F missions (`--followers` for others) on the `tx2-maxn` device for each link profile (`ideal`,
`wifi-a2g-300m`, `wifi-a2a`; `--link` for others). Links only shape the device clock: the wall
clock is what this machine took, the device clock what a TX2 swarm on that radio would have.
Per stage: p50 / p95 over the measured frames (per-follower stages pooled over the followers).
Per critical-path part (see `missions.critical_path`): p50 / p95; the parts of one frame add up to
its e2e time. `model e2e` is `emulation.predict_frame` for the same profile and message sizes.
"""

from __future__ import annotations

from pathlib import Path

from bench import missions, plots
from bench.harness import Options, markdown_table
from skyseg_edge.nodes.records import stage_statistics

NAME = "latency"
TITLE = "End-to-end latency per stage"

FRAMES, QUICK_FRAMES = 20, 3
WARMUP_FRAMES = 1
FOLLOWERS = (3,)
LINKS = ("ideal", "wifi-a2g-300m", "wifi-a2a")
CLOCKS = {"wall": "wall_ms", "device": "device_ms"}


def figures(flown: missions.Flown) -> dict:
    records = flown.measured_records
    return {
        "mission": flown.mission.to_json(),
        "command": flown.command,
        "run_dir": str(flown.out_dir),
        "stages_ms": stage_statistics(records),
        "critical_path_ms": {clock: missions.path_statistics(records, key) for clock, key in CLOCKS.items()},
        "e2e_ms": {clock: [round(r["stages"]["e2e"][key], 3) for r in records] for clock, key in CLOCKS.items()},
        "model_e2e_ms": missions.predicted_e2e_ms(flown),
    }


def measure(options: Options) -> dict:
    frames = options.pick("frames", FRAMES, QUICK_FRAMES)
    warmup = options.pick("warmup_frames", WARMUP_FRAMES, WARMUP_FRAMES)
    runs = []
    for followers in options.pick("followers", FOLLOWERS, FOLLOWERS):
        for link in options.pick("links", LINKS, LINKS):
            mission = missions.Mission(followers, frames + warmup, warmup, link=link)
            runs.append(figures(missions.fly(mission, options, NAME)))
    return {"frames": frames, "warmup_frames": warmup, "runs": runs}


def _label(run: dict) -> str:
    mission = run["mission"]
    return f"{mission['name']} {mission['link']}"


def markdown(result: dict) -> str:
    e2e_rows, path_rows = [], []
    for run in result["runs"]:
        e2e = run["stages_ms"]["e2e"]
        model = run["model_e2e_ms"]
        e2e_rows.append([_label(run), f"{e2e['p50']:.1f}", f"{e2e['p95']:.1f}", f"{e2e['device_p50']:.1f}",
                         f"{e2e['device_p95']:.1f}", "-" if model is None else f"{model:.1f}"])
        device = run["critical_path_ms"]["device"]
        path_rows.append([_label(run), *(f"{device[part]['p50']:.1f}" for part in missions.PARTS),
                          f"{device['e2e']['p50']:.1f}"])
    sections = [
        f"{result['frames']} frames per mission after {result['warmup_frames']} warm-up frame(s), device tx2-maxn.",
        markdown_table(["mission / link", "e2e wall p50 ms", "wall p95", "e2e device p50 ms", "device p95",
                        "model e2e ms"], e2e_rows),
        "Critical path on the device clock, p50 ms of each part (the parts of one frame add up to its e2e):\n\n"
        + markdown_table(["mission / link", *missions.PARTS, "e2e"], path_rows),
    ]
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
