"""Soak: a long mission with the real swarm launcher, every node's resident memory sampled.

`python -m skyseg_edge swarm` flies a mission of at least 500 frames (the full run) over a small
world (`bench.nodes.small_world`: 400x300 scenes, the FloodNet capture setting, 400x300
captures, the smallest the runtime's `--camera` offers). Every second the bench reads VmRSS from
/proc/PID/status of the launcher and of each node it started (found by their command lines,
which name the run folder), with how many frames were written then.

Figures: frames flown and lost, RSS per node at warm-up and at the end, growth % in between, the
trend, the peak, and processes left behind. A node's RSS swings by about 15% within each frame
(the models' activations come and go), so both ends are medians over a window of frames: at
warm-up the samples taken while frames WARMUP..WARMUP+W were flown, at the end those of the last
W frames (WARMUP and W a tenth of the mission, at least 10 and 5 frames). The trend is the
least-squares slope of RSS over frames after warm-up, in MiB per 100 frames. Must hold: no frame
lost, nothing left behind, and in the full run a growth below 5% for every node (the launcher's
own process is measured and shown, not checked).
"""

from __future__ import annotations

import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench import nodes, plots
from bench.harness import REPO_ROOT, BenchError, FigureMismatch, Options, markdown_table

NAME = "soak"
TITLE = "Soak: resident memory over a long mission"

FRAMES, QUICK_FRAMES = 500, 30
FOLLOWERS = 2
SAMPLE_S = 1.0
GROWTH_LIMIT_PCT = 5.0

MISSION_LIMIT_S, QUICK_MISSION_LIMIT_S = 5400, 400
_FOLLOWER = re.compile(r" follower .*--id (\d+)")


def _node_of(cmdline: str) -> str | None:
    """Which node a process of the run is, from its command line."""
    if " -m skyseg_edge swarm " in cmdline:
        return "swarm"
    if " -m skyseg_edge leader " in cmdline:
        return "leader"
    match = _FOLLOWER.search(cmdline)
    return f"follower-{match.group(1)}" if match else None


def warmup_frames(frames: int) -> int:
    return max(10, frames // 10)


def window_frames(frames: int) -> int:
    return max(5, frames // 10)


def _sample(out: Path) -> dict[str, int]:
    rss = {}
    for pid, cmdline in nodes.processes_mentioning(str(out)):
        node = _node_of(cmdline)
        kib = nodes.rss_kib(pid) if node else None
        if node and kib:
            rss[node] = kib
    return rss


def memory_figures(samples: list[dict], frames: int) -> dict[str, dict]:
    """Per node: RSS (KiB) at warm-up and at the end, growth %, peak (module docstring)."""
    warm, window = warmup_frames(frames), window_frames(frames)
    figures = {}
    names = sorted({name for sample in samples for name in sample["rss_kib"]})
    for name in names:
        series = [(s["frames"], s["rss_kib"][name]) for s in samples if name in s["rss_kib"]]
        at_warmup = [kib for done, kib in series if warm <= done < warm + window]
        end = [kib for done, kib in series if frames - window <= done < frames]
        after = [(done, kib) for done, kib in series if warm <= done < frames]
        if not at_warmup or not end:
            figures[name] = {"warmup_kib": None, "end_kib": None, "growth_pct": None, "trend_mib_per_100_frames": None,
                             "peak_kib": max((kib for _, kib in series), default=None)}
            continue
        warm_kib, end_kib = statistics.median(at_warmup), statistics.median(end)
        slope = statistics.linear_regression([d for d, _ in after], [k for _, k in after]).slope \
            if len({d for d, _ in after}) > 1 else 0.0
        figures[name] = {"warmup_kib": int(warm_kib), "end_kib": int(end_kib),
                         "growth_pct": round(100 * (end_kib - warm_kib) / warm_kib, 2),
                         "trend_mib_per_100_frames": round(slope * 100 / 1024, 2),
                         "peak_kib": max(kib for _, kib in series)}
    return figures


def measure(options: Options) -> dict:
    from bench.missions import weights

    frames = options.pick("frames", FRAMES, QUICK_FRAMES)
    (followers,) = options.pick("followers", (FOLLOWERS,), (FOLLOWERS,))[:1]
    out = options.runs_dir / NAME / f"L-{followers}F-{frames}"
    out.mkdir(parents=True, exist_ok=True)
    cache = options.runs_dir / "scenes-small"
    dataset = nodes.small_world(cache, frames)
    leader_weights, follower_weights = weights(options)
    command = [sys.executable, "-m", "skyseg_edge", "swarm", "--quiet", "--no-pictures",
               "--followers", str(followers), "--frames", str(frames), "--out", str(out),
               "--camera", nodes.CAMERA, "--dataset", dataset, "--scene-cache", str(cache),
               "--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights)]
    limit_s = QUICK_MISSION_LIMIT_S if options.quick else MISSION_LIMIT_S
    samples = []
    started = time.monotonic()
    with open(out / "swarm.log", "w", encoding="utf-8") as log:
        swarm = subprocess.Popen(command, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT,
                                 start_new_session=True)
        launcher = nodes.NodeProcess("swarm", command, out / "swarm.log", process=swarm)
        try:
            while swarm.poll() is None:
                if time.monotonic() - started > limit_s:
                    launcher.stop()
                    raise BenchError(f"soak mission ran past {limit_s} s; see {out}")
                done = len(nodes.read_records(out / "frames.jsonl"))
                samples.append({"t_s": round(time.monotonic() - started, 1), "frames": done,
                                "rss_kib": _sample(out)})
                time.sleep(SAMPLE_S)
        except BaseException:
            launcher.stop()
            raise
    code = swarm.returncode
    wall_s = time.monotonic() - started
    time.sleep(0.5)
    left = nodes.kill_left_behind(str(out))
    records = nodes.read_records(out / "frames.jsonl")
    summary = nodes.read_json(out / "summary.json") or {}
    memory = memory_figures(samples, frames)
    growths = {name: f["growth_pct"] for name, f in memory.items() if name != "swarm"}
    result = {
        "frames_planned": frames,
        "followers": followers,
        "camera": nodes.CAMERA,
        "scene_hw": list(nodes.SCENE_HW),
        "warmup_frames": warmup_frames(frames),
        "window_frames": window_frames(frames),
        "frames_flown": len(records),
        "frames_lost": frames - len({r["scene_index"] for r in records}),
        "frames_degraded": sum(r["degraded"] for r in records),
        "swarm_exit": code,
        "malformed": summary.get("malformed", {}),
        "memory": memory,
        "max_growth_pct": max((g for g in growths.values() if g is not None), default=None),
        "samples": samples,
        "processes_left_behind": len(left),
        "left_behind": [cmd[:200] for _, cmd in left],
        "wall_s": round(wall_s, 1),
        "command": command,
        "run_dir": str(out),
    }
    checks = [("swarm exit", code != 0), ("frames lost", result["frames_lost"] != 0),
              ("processes left behind", bool(left)),
              ("no memory figure for a node", any(g is None for g in growths.values()) or len(growths) < followers + 1)]
    if not options.quick:
        checks.append((f"growth >= {GROWTH_LIMIT_PCT}%", any(g is not None and g >= GROWTH_LIMIT_PCT
                                                             for g in growths.values())))
    result["checks_failed"] = [name for name, bad in checks if bad]
    if result["checks_failed"]:
        raise FigureMismatch(f"soak: {', '.join(result['checks_failed'])}; see {out}", result)
    return result


def markdown(result: dict) -> str:
    rows = []
    for name, f in result["memory"].items():
        if f["warmup_kib"] is None:
            rows.append([name, "-", "-", "-", "-", f"{(f['peak_kib'] or 0) / 1024:.1f}"])
            continue
        rows.append([name, f"{f['warmup_kib'] / 1024:.1f}", f"{f['end_kib'] / 1024:.1f}",
                     f"{f['growth_pct']:+.2f}%", f"{f['trend_mib_per_100_frames']:+.2f}", f"{f['peak_kib'] / 1024:.1f}"])
    verdict = "all checks passed" if not result["checks_failed"] else "FAILED: " + ", ".join(result["checks_failed"])
    return "\n\n".join([
        f"L-{result['followers']}F, {result['frames_planned']} frames, {result['camera']} captures over "
        f"{result['scene_hw'][1]}x{result['scene_hw'][0]} scenes; warm-up {result['warmup_frames']} frames, "
        f"windows of {result['window_frames']} frames; "
        f"{result['wall_s']} s. Frames flown {result['frames_flown']}, lost {result['frames_lost']}, degraded "
        f"{result['frames_degraded']}; processes left behind {result['processes_left_behind']}. {verdict}.",
        markdown_table(["process", "RSS at warm-up MiB", "RSS at end MiB", "growth", "trend MiB / 100 frames",
                        "peak MiB"], rows),
    ])


def draw(result: dict, prefix: Path) -> list[Path]:
    series = {}
    for name in result["memory"]:
        points = [(s["frames"], s["rss_kib"][name] / 1024) for s in result["samples"] if name in s["rss_kib"]]
        if points:
            series[name] = ([p[0] for p in points], [p[1] for p in points])
    if not series:
        return []
    return [plots.line_chart(prefix.with_name(prefix.name + "-rss.png"), "resident memory over the mission",
                             "frames written", "RSS MiB", series)]
