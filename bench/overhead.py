"""Runtime overhead per frame: everything but model inference, on loopback without emulation.

Missions L-F, L-2F, L-3F with `--board host --link ideal` (device time = wall time, no link
model). Per frame, on the wall clock (`missions.critical_path`):

    model inference = leader_inference + upsample                 (leader: logits, then labels +
                    + follower_inference + follower_postprocess     probabilities at the output size)
                      of the follower whose result arrived last
    overhead        = e2e - model inference
                    = capture + selection + request + result_transit + waiting + fusion + other

(capture: leader's + that follower's; request: that request's transit; waiting: from the
leader's first request to that result, the time in none of that follower's stages: the requests
sent before its own, queues, its wait for peers' BN stats, the leader's decode; other: the
leader's time between its stages). Target: overhead at
most 5% of the frame's wall time. Plus the transport's publish-to-decoded time of a 600x400
result between two processes (`bench.transport`), target p50 at most 2 ms.

Recording (`--record`, docs/recording.md): each mission flies again with every node recording,
right after the one without; its cost is the difference of the two e2e p50s over the one
without (target at most 5%; both missions on the same host load, one after the other). On a
loaded host that difference is noise, so the recorder's own work is measured too
(`measure_recorder_work`): a leader's recorder fed one L-3F frame's traffic (three 600x400
results in, three requests out) and its viewer channels, per frame, against the e2e p50.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from bench import missions, plots, transport
from bench.harness import Options, markdown_table

NAME = "overhead"
TITLE = "Runtime overhead per frame"

FRAMES, QUICK_FRAMES = 20, 3
WARMUP_FRAMES = 1
FOLLOWERS = (1, 2, 3)
OVERHEAD_TARGET_PCT = 5.0
OVERHEAD_PARTS = tuple(part for part in missions.PARTS if part not in missions.MODEL_PARTS)
RECORDING_TARGET_PCT = 5.0
RECORDER_FRAMES, QUICK_RECORDER_FRAMES = 20, 5


def measure_recorder_work(frames: int, directory: Path) -> dict:
    """A leader's `MissionRecorder` fed `frames` L-3F frames: the caller's cost of handing over a
    payload (the Transport's tap) and the writer thread's work per frame (from the first message
    to the index written, with nothing else running in the process; and the process's CPU time)."""
    import time

    from skyseg_edge.data import colorize
    from skyseg_edge.protocol import PatchRequest, RefinementResult, encode
    from skyseg_edge.recording.recorder import MissionRecorder

    rng = np.random.default_rng(0)
    results = [encode(RefinementResult(frame_id=0, follower_id=i, patch=(0, i - 1),
                                       labels=rng.integers(0, 10, (400, 600)).astype(np.int16),
                                       probabilities=rng.random((400, 600), dtype=np.float32)),
                      swarm="skyseg", sender=f"follower-{i}") for i in (1, 2, 3)]
    request = encode(PatchRequest(frame_id=0, follower_id=1, scene_index=0, patch=(0, 0), grid=(2, 2),
                                  box=(0, 0, 1200, 800), box_gps=((0.0, 0.0),) * 4, capture_hw=(400, 600),
                                  deadline_device_ms=0.0, participants=(1, 2, 3)), swarm="skyseg", sender="leader")
    # Maps of regions (20 px blocks) as a segmentation gives, and a capture with texture.
    coarse = np.kron(rng.integers(0, 10, (20, 30)), np.ones((20, 20), np.int64)).astype(np.int16)
    fused = np.kron(coarse, np.ones((2, 2), np.int16))
    image = np.clip(colorize(coarse).astype(np.int16) + rng.integers(-20, 20, (400, 600, 3)), 0, 255).astype(np.uint8)
    record = {"frame": 0, "scene_index": 0, "degraded": False, "miou": 0.0, "followers_alive": [1, 2, 3],
              "stages": {"e2e": {"wall_ms": 1.0, "device_ms": 1.0}}, "leader_bytes": {}}
    cells = [(i, (0, 0, 600, 400), True, (255, 0, 0)) for i in (1, 2, 3)]
    path = directory / "recorder-work.mcap"
    tap_ns = []
    started, cpu_started = time.perf_counter(), time.process_time()
    with MissionRecorder(path, node="leader", swarm="skyseg") as recorder:
        for frame in range(frames):
            for i, payload in enumerate(results, start=1):
                before = time.perf_counter_ns()
                recorder.wire("received", f"skyseg/result/{i}", payload, time.time_ns())
                tap_ns.append(time.perf_counter_ns() - before)
                recorder.wire("sent", f"skyseg/patch/{i}", request, time.time_ns())
            recorder.frame({**record, "frame": frame}, image, coarse, fused, cells, 10)
    work_ms = (time.perf_counter() - started) * 1000.0 / frames
    cpu_ms = (time.process_time() - cpu_started) * 1000.0 / frames
    size = path.stat().st_size
    path.unlink()
    return {"frames": frames, "writer_ms_per_frame": round(work_ms, 2), "cpu_ms_per_frame": round(cpu_ms, 2),
            "tap_us_p50": round(float(np.percentile(tap_ns, 50)) / 1000.0, 2),
            "mcap_bytes_per_frame": size // frames}


def figures(flown: missions.Flown) -> dict:
    paths = [missions.critical_path(record, "wall_ms") for record in flown.measured_records]
    inference = np.array([sum(p[part] for part in missions.MODEL_PARTS) for p in paths])
    e2e = np.array([p["e2e"] for p in paths])
    overhead = e2e - inference
    percent = 100 * overhead / e2e
    return {
        "mission": flown.mission.to_json(),
        "command": flown.command,
        "run_dir": str(flown.out_dir),
        "e2e_ms": missions.percentiles(e2e),
        "model_inference_ms": missions.percentiles(inference),
        "overhead_ms": missions.percentiles(overhead),
        "overhead_pct": missions.percentiles(percent),
        "overhead_pct_of_total": round(float(100 * overhead.sum() / e2e.sum()), 3),
        "meets_target": bool(np.percentile(percent, 50) <= OVERHEAD_TARGET_PCT),
        "parts_mean_ms": {part: round(float(np.mean([p[part] for p in paths])), 3) for part in missions.PARTS},
        "parts_ms": {part: missions.percentiles(p[part] for p in paths) for part in missions.PARTS},
        "per_frame": [{"e2e_ms": round(p["e2e"], 3), "overhead_ms": round(o, 3), "last_follower": p["last_follower"]}
                      for p, o in zip(paths, overhead)],
    }


def measure(options: Options) -> dict:
    frames = options.pick("frames", FRAMES, QUICK_FRAMES)
    warmup = options.pick("warmup_frames", WARMUP_FRAMES, WARMUP_FRAMES)
    runs, recording = [], []
    for followers in options.pick("followers", FOLLOWERS, FOLLOWERS):
        mission = missions.Mission(followers, frames + warmup, warmup, device="host", link="ideal")
        runs.append(figures(missions.fly(mission, options, NAME)))
        recorded = figures(missions.fly(dataclasses.replace(mission, record=True), options, NAME))
        without, with_record = runs[-1]["e2e_ms"]["p50"], recorded["e2e_ms"]["p50"]
        mcap_bytes = sum(p.stat().st_size for p in Path(recorded["run_dir"]).glob("*.mcap"))
        recording.append({"mission": mission.name, "e2e_p50_ms": without, "e2e_p50_recording_ms": with_record,
                          "cost_pct": round(100 * (with_record - without) / without, 2),
                          "mcap_bytes_per_frame": mcap_bytes // (frames + warmup),
                          "meets_target": 100 * (with_record - without) / without <= RECORDING_TARGET_PCT})
    work = measure_recorder_work(QUICK_RECORDER_FRAMES if options.quick else RECORDER_FRAMES,
                                 options.runs_dir)
    for entry, run in zip(recording, runs):
        entry["recorder_work_pct"] = round(100 * work["writer_ms_per_frame"] / run["e2e_ms"]["p50"], 2)
    return {"frames": frames, "warmup_frames": warmup, "target_pct": OVERHEAD_TARGET_PCT, "runs": runs,
            "recording": recording, "recording_target_pct": RECORDING_TARGET_PCT, "recorder_work": work,
            "result_transit": transport.measure_result_transit(options.quick)}


def markdown(result: dict) -> str:
    rows, part_rows = [], []
    for run in result["runs"]:
        name = run["mission"]["name"]
        rows.append([name, f"{run['e2e_ms']['p50']:.1f}", f"{run['model_inference_ms']['p50']:.1f}",
                     f"{run['parts_mean_ms']['follower_inference']:.1f}", f"{run['overhead_ms']['p50']:.1f}",
                     f"{run['overhead_pct']['p50']:.2f}%", f"{run['overhead_pct']['p95']:.2f}%",
                     "yes" if run["meets_target"] else "**no**"])
        part_rows.append([name, *(f"{run['parts_mean_ms'][part]:.2f}" for part in OVERHEAD_PARTS),
                          f"{sum(run['parts_mean_ms'][part] for part in OVERHEAD_PARTS):.2f}"])
    transit = result["result_transit"]
    publish = transit["publish_to_decoded"]
    height, width = transit["hw"]
    recording_rows = [[r["mission"], f"{r['e2e_p50_ms']:.1f}", f"{r['e2e_p50_recording_ms']:.1f}",
                       f"{r['cost_pct']:+.2f}%", f"{r['mcap_bytes_per_frame'] / 1e6:.2f}",
                       f"{r.get('recorder_work_pct', float('nan')):.2f}%",
                       "yes" if r["meets_target"] else "**no**"] for r in result.get("recording", [])]
    work = result.get("recorder_work", {})
    return "\n\n".join([
        f"`--board host --link ideal`, {result['frames']} frames per mission after {result['warmup_frames']} "
        f"warm-up frame(s). Overhead = e2e - model inference of the critical path (target <= "
        f"{result['target_pct']:g}% of e2e, p50 over frames).",
        markdown_table(["mission", "e2e p50 ms", "model inference p50 ms", "of which follower (mean) ms",
                        "overhead p50 ms", "overhead p50", "overhead p95", "target met"], rows),
        "Where the overhead goes, mean ms per frame (the parts add up to the mean overhead):\n\n"
        + markdown_table(["mission", *OVERHEAD_PARTS, "total"], part_rows),
        f"Recording (`--record`, every node; target <= {result.get('recording_target_pct', RECORDING_TARGET_PCT):g}% "
        "of e2e p50):\n\n" + markdown_table(["mission", "e2e p50 ms", "e2e p50 recording ms", "cost",
                                             "MB recorded per frame (all nodes)", "leader recorder work / e2e",
                                             "target met"], recording_rows)
        + (f"\n\nThe leader's recorder, one L-3F frame (3 results in, 3 requests out, viewer channels): "
           f"{work['writer_ms_per_frame']:.1f} ms of writer-thread work per frame ({work['cpu_ms_per_frame']:.1f} ms "
           f"of CPU), {work['tap_us_p50']:.1f} us "
           f"per payload handed over (p50), {work['mcap_bytes_per_frame'] / 1e6:.2f} MB per frame."
           if work else ""),
        f"RefinementResult {width}x{height} ({transit['payload_bytes']:,} B), follower process -> leader process, "
        f"{transit['count']} results: publish-to-decoded p50 {publish['p50_ms']:.3f} ms, "
        f"p95 {publish['p95_ms']:.3f} ms "
        f"(target p50 <= {transit['target_p50_ms']:g} ms: {'met' if transit['meets_target'] else 'NOT met'}); "
        f"received-to-decoded p50 {transit['received_to_decoded']['p50_ms']:.3f} ms.",
    ])


def draw(result: dict, prefix: Path) -> list[Path]:
    runs = result["runs"]
    parts = {part: [max(0.0, run["parts_mean_ms"][part]) for run in runs] for part in OVERHEAD_PARTS}
    return [plots.stacked_bars(prefix.with_name(f"{prefix.name}-parts.png"), "runtime overhead per frame (mean)",
                               "wall ms", [run["mission"]["name"] for run in runs], parts, total_format="{:,.1f}")]
