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
"""

from __future__ import annotations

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
    runs = []
    for followers in options.pick("followers", FOLLOWERS, FOLLOWERS):
        mission = missions.Mission(followers, frames + warmup, warmup, device="host", link="ideal")
        runs.append(figures(missions.fly(mission, options, NAME)))
    return {"frames": frames, "warmup_frames": warmup, "target_pct": OVERHEAD_TARGET_PCT, "runs": runs,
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
    return "\n\n".join([
        f"`--board host --link ideal`, {result['frames']} frames per mission after {result['warmup_frames']} "
        f"warm-up frame(s). Overhead = e2e - model inference of the critical path (target <= "
        f"{result['target_pct']:g}% of e2e, p50 over frames).",
        markdown_table(["mission", "e2e p50 ms", "model inference p50 ms", "of which follower (mean) ms",
                        "overhead p50 ms", "overhead p50", "overhead p95", "target met"], rows),
        "Where the overhead goes, mean ms per frame (the parts add up to the mean overhead):\n\n"
        + markdown_table(["mission", *OVERHEAD_PARTS, "total"], part_rows),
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
