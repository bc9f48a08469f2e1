"""Fly missions with the real local swarm and read what they wrote.

Each mission is one `python -m skyseg_edge swarm` run (a leader and N followers as processes
talking over Zenoh on loopback), with pictures off, into its own folder under the results
folder's `runs/`. The scenes are generated once into a cache shared by every run of an
invocation. A mission's first `warmup_frames` frames (torch's first passes, connections) are
flown but left out of the latency figures; byte figures count every frame.

The critical path of a frame (`critical_path`) splits its end-to-end time into parts that add up
exactly: the leader's stages, and for the follower whose result arrived last its stages plus
the time from the leader's first request to that result that is in none of them (`waiting`:
the requests sent before its own, queues, its wait for peers' BN statistics, the leader's
decode). Under --pipeline a frame's `previous_frame` (its forward pass done, waiting for the
leader to finish the previous frame) is a part of its own. The frame
records carry no arrival times, so the last follower is the one with the longest recorded path
(request transit + capture + inference + postprocess + result transit); with requests sent
together this is the last to arrive unless another follower started late.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.harness import REPO_ROOT, BenchError, Options
from skyseg_edge.config import PAPER_BN_TOPOLOGY
from skyseg_edge.nodes import stages
from skyseg_edge.presets import PAPER, preset_defaults
from skyseg_edge.protocol import PAPER_WIRE

#: Capture settings (`--camera`): the paper's SDD (600x400 captures) and FloodNet (400x300).
CAMERAS = {"sdd": (400, 600), "floodnet": (300, 400)}
#: A swarm run may take this long before the bench gives up on it.
MISSION_TIMEOUT_S = 1800
#: Wall-clock waits of the nodes (`--deadline-ms`, `--peer-wait-ms`), far above the swarm's
#: defaults: a bench frame must not be degraded because the host is slow; a follower that dies
#: is still noticed at once (liveliness).
DEADLINE_MS = 300_000
PEER_WAIT_MS = 120_000
#: After Ctrl-C, how long the swarm launcher gets to stop its processes.
STOP_GRACE_S = 30
#: Fused grid of the selection: 2x2 up to four followers, 3x3 up to nine.
GRID_FOR_FOLLOWERS = ((4, (2, 2)), (9, (3, 3)))

#: Critical-path parts, in frame order; `MODEL_PARTS` are model inference, the rest overhead.
PARTS = ("capture", "leader_inference", "previous_frame", "selection", "request", "follower_inference",
         "result_transit", "waiting", "fusion", "other")
MODEL_PARTS = ("leader_inference", "follower_inference")


def grid_for(followers: int) -> tuple[int, int]:
    """The smallest square selection grid with a cell for every follower."""
    for most, grid in GRID_FOR_FOLLOWERS:
        if followers <= most:
            return grid
    raise BenchError(f"{followers} followers need a grid larger than 3x3")


def mission_name(followers: int) -> str:
    """The paper's names: L-F, L-2F, L-3F, ..."""
    return "L-F" if followers == 1 else f"L-{followers}F"


@dataclass(frozen=True)
class Mission:
    """One swarm run: `frames` flown, the first `warmup_frames` left out of latencies."""

    followers: int
    frames: int
    warmup_frames: int = 0
    camera: str = "sdd"
    device: str = "tx2-maxn"
    link: str = "ideal"
    #: Every node records its side (`--record`, docs/recording.md).
    record: bool = False
    #: `--preset` (skyseg_edge/presets.py): the result wire, the BN topology and the leader's
    #: pipelining together.
    preset: str = PAPER
    #: The result wire (`--wire`, docs/wire-format.md); None: the preset's.
    wire: str | None = None
    #: Where the BN statistics go (`--bn-topology`, docs/algorithms.md); None: the preset's.
    bn_topology: str | None = None
    #: The leader segments the next frame while it finishes this one (`--pipeline`, docs/runtime.md); None: the preset's.
    pipeline: bool | None = None

    @property
    def name(self) -> str:
        return mission_name(self.followers)

    def option(self, dest: str):
        """The value the mission flies with for a preset's option (`wire`, `bn_topology`, `pipeline`)."""
        value = getattr(self, dest)
        return preset_defaults(self.preset)[dest] if value is None else value

    @property
    def variant(self) -> str:
        """What the mission changes from the paper's, for its folder name: '-fast', '-compact-star',
        '-pipeline', '-fast-unpipelined'."""
        parts = [] if self.preset == PAPER else [self.preset]
        parts += [value for dest, paper in (("wire", PAPER_WIRE), ("bn_topology", PAPER_BN_TOPOLOGY))
                  if (value := getattr(self, dest)) is not None and value != paper]
        if self.pipeline is not None and self.pipeline != preset_defaults(self.preset)["pipeline"]:
            parts.append("pipeline" if self.pipeline else "unpipelined")
        return "".join(f"-{part}" for part in parts)

    @property
    def grid(self) -> tuple[int, int]:
        return grid_for(self.followers)

    def to_json(self) -> dict:
        return {"name": self.name, "followers": self.followers, "frames": self.frames,
                "warmup_frames": self.warmup_frames, "camera": self.camera, "capture_hw": list(CAMERAS[self.camera]),
                "grid": list(self.grid), "device": self.device, "link": self.link, "record": self.record,
                "preset": self.preset, "wire": self.option("wire"), "bn_topology": self.option("bn_topology"),
                "pipeline": self.option("pipeline")}


@dataclass
class Flown:
    """A mission's output: summary.json, every frame record, every node's counters."""

    mission: Mission
    out_dir: Path
    command: list[str]
    summary: dict
    records: list[dict]
    reports: dict[str, dict]
    wall_s: float

    @property
    def measured_records(self) -> list[dict]:
        """The frame records after the warm-up frames."""
        return self.records[self.mission.warmup_frames:]


def follower_results(follower_weights: str | Path, count: int, scene_cache: str = "") -> tuple[list, int]:
    """`count` real follower results (RefinementResults, 600x400) and the checkpoint's class
    count: the follower checkpoint, adapting, on the first cells of the synthetic test split's
    first scene, in this process."""
    from skyseg_edge.config import MissionConfig
    from skyseg_edge.models import load_checkpoint
    from skyseg_edge.pipeline import FollowerModel, follower_step
    from skyseg_edge.protocol import RefinementResult
    from skyseg_edge.world import mission_world

    world = mission_world(MissionConfig(camera="sdd", scene_cache=scene_cache))
    model = FollowerModel(load_checkpoint(follower_weights), adapt=True)
    results = []
    for cell in world.cells(0)[:count]:
        output = follower_step(model, world.follower_image(0, world.box_over_the_wire(0, cell)))
        results.append(RefinementResult(frame_id=0, follower_id=1, patch=(0, 0), labels=output.labels,
                                        probabilities=output.probabilities))
    return results, model.num_classes


def weights(options: Options) -> tuple[Path, Path]:
    """The leader's and the followers' checkpoints: the given ones, else the shipped ones (the suburban world's)."""
    from skyseg_edge.models import shipped_weights

    paths = []
    for role, given in (("leader", options.leader_weights), ("follower", options.follower_weights)):
        path = Path(given) if given else shipped_weights(role)
        if not path.exists():
            raise BenchError(f"no {role} checkpoint at {path}; pass --{role}-weights "
                             f"(byte counts and latencies do not depend on what the model learned)")
        paths.append(path.resolve())
    return paths[0], paths[1]


def _stop(swarm: subprocess.Popen) -> None:
    """Ctrl-C for the swarm launcher, which stops every UAV process; SIGKILL if it hangs."""
    swarm.send_signal(signal.SIGINT)
    try:
        swarm.wait(timeout=STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        swarm.kill()
        swarm.wait()


def _read_json_lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def fly(mission: Mission, options: Options, suite: str) -> Flown:
    """Run one mission with `python -m skyseg_edge swarm`; raise BenchError if it did not complete."""
    leader_weights, follower_weights = weights(options)
    out_dir = options.runs_dir / suite / (f"{mission.name}-{mission.camera}-{mission.link.replace(',', '_')}"
                                          + ("-record" if mission.record else "") + mission.variant)
    grid = mission.grid
    command = [
        sys.executable, "-m", "skyseg_edge", "swarm", "--quiet", "--no-pictures",
        "--followers", str(mission.followers), "--frames", str(mission.frames), "--out", str(out_dir),
        "--grid", f"{grid[0]}x{grid[1]}", "--camera", mission.camera,
        "--board", mission.device, "--link", mission.link, "--preset", mission.preset,
        *(["--wire", mission.wire] if mission.wire is not None else []),
        *(["--bn-topology", mission.bn_topology] if mission.bn_topology is not None else []),
        *([] if mission.pipeline is None else ["--pipeline" if mission.pipeline else "--no-pipeline"]),
        "--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights),
        "--scene-cache", str(options.runs_dir / "scenes"),
        "--deadline-ms", str(DEADLINE_MS), "--peer-wait-ms", str(PEER_WAIT_MS),
        *(["--record", str(out_dir / "mission.mcap")] if mission.record else []),
    ]
    out_dir.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    with open(out_dir / "swarm.log", "w", encoding="utf-8") as log:
        # Its own session: a Ctrl-C reaches the bench alone, which passes on exactly one.
        swarm = subprocess.Popen(command, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT,
                                 start_new_session=True)
        try:
            code = swarm.wait(timeout=MISSION_TIMEOUT_S)
        except (KeyboardInterrupt, subprocess.TimeoutExpired) as stopped:
            _stop(swarm)
            if isinstance(stopped, KeyboardInterrupt):
                raise
            raise BenchError(f"mission {mission.name} ran past {MISSION_TIMEOUT_S} s; see {out_dir}") from None
    wall_s = time.monotonic() - started
    if code != 0:
        tail = (out_dir / "swarm.log").read_text()[-2000:]
        raise BenchError(f"mission {mission.name} ({mission.link}) failed with exit {code}; "
                         f"logs in {out_dir}:\n{tail}")
    summary = json.loads((out_dir / "summary.json").read_text())
    records = _read_json_lines(out_dir / "frames.jsonl")
    if summary["frames_degraded"] or len(records) != mission.frames:
        raise BenchError(f"mission {mission.name} ({mission.link}): {summary['frames_degraded']} of "
                         f"{len(records)} frames degraded (expected {mission.frames} complete ones); see {out_dir}")
    reports = {"leader": json.loads((out_dir / "leader.json").read_text())}
    for follower_id in range(1, mission.followers + 1):
        reports[f"follower-{follower_id}"] = json.loads((out_dir / f"follower-{follower_id}.json").read_text())
    return Flown(mission, out_dir, command, summary, records, reports, wall_s)


# -- latency -----------------------------------------------------------------------------------


def percentiles(values) -> dict[str, float]:
    """p50 and p95 (rounded to 0.001) of a non-empty sequence."""
    p50, p95 = np.percentile(np.asarray(list(values), dtype=np.float64), [50, 95])
    return {"p50": round(float(p50), 3), "p95": round(float(p95), 3)}


def critical_path(record: dict, clock: str) -> dict[str, float]:
    """One frame's end-to-end time split into PARTS on `clock` (`wall_ms` or `device_ms`), plus
    `e2e` and `last_follower` (module docstring). The parts add up to `e2e`."""
    stage = {name: times[clock] for name, times in record["stages"].items()}
    followers = sorted({name.split("/")[1] for name in stage if "/" in name})
    if not followers:
        raise BenchError(f"frame {record['frame']} has no follower stages")
    path = {f: sum(stage[f"{s}/{f}"] for s in stages.FOLLOWER_PATH) for f in followers}
    last = max(followers, key=path.get)

    def of(name: str) -> float:
        return stage[f"{name}/{last}"]

    parts = {
        "capture": stage[stages.LEADER_CAPTURE] + of(stages.FOLLOWER_CAPTURE),
        "leader_inference": stage[stages.LEADER_INFERENCE] + stage[stages.UPSAMPLE],
        "selection": stage[stages.SELECTION],
        "request": of(stages.REQUEST_TRANSIT),
        "follower_inference": of(stages.FOLLOWER_INFERENCE) + of(stages.FOLLOWER_POSTPROCESS),
        "result_transit": of(stages.RESULT_TRANSIT),
        "previous_frame": stage.get(stages.PREVIOUS_FRAME, 0.0),  # --pipeline only
        "waiting": stage[stages.REQUEST_SEND] + stage[stages.RESULT_WAIT] - path[last],
        "fusion": stage[stages.FUSION],
        "other": (stage[stages.E2E] - stage.get(stages.PREVIOUS_FRAME, 0.0)
                  - sum(stage[name] for name in stages.LEADER_STAGES)),
    }
    return {**parts, "e2e": stage[stages.E2E], "last_follower": last}


def path_statistics(records: list[dict], clock: str) -> dict[str, dict[str, float]]:
    """p50 / p95 of every critical-path part and of e2e over frames."""
    paths = [critical_path(record, clock) for record in records]
    return {part: percentiles(p[part] for p in paths) for part in (*PARTS, "e2e")}


def predicted_e2e_ms(flown: Flown, *, bnstats: bool = True) -> float | None:
    """The frame latency `emulation.predict_frame` gives for this mission: the link profile's
    model scheduled in one place (so a swarm-wide channel sees every message), with the mission's
    payload sizes and its median selection and fusion times; None on the `host` device."""
    from skyseg_edge.emulation import LinkModel, get_device_profile, parse_link_profile, predict_frame
    from skyseg_edge.nodes.records import stage_statistics

    mission = flown.mission
    device = get_device_profile(mission.device)
    if device.is_wall_clock:
        return None
    sizes = {kind: tally["payload_bytes"] // max(tally["messages"], 1)
             for kind, tally in flown.summary["bytes"].items()}
    statistics = stage_statistics(flown.measured_records)
    capture_hw = CAMERAS[mission.camera]
    prediction = predict_frame(
        device, LinkModel(parse_link_profile(mission.link)), [f"follower-{i}" for i in range(1, mission.followers + 1)],
        request_bytes=sizes["patch_request"], result_bytes=sizes["result"],
        bnstats_bytes_per_peer=sizes["bnstats"] if bnstats else 0, leader_hw=capture_hw, follower_hw=capture_hw,
        selection_ms=statistics[stages.SELECTION]["device_p50"], fusion_ms=statistics[stages.FUSION]["device_p50"],
    )
    return round(prediction.latency_ms, 1)
