"""Chaos: a real mission under process faults and a lossy link; nothing may be lost or left behind.

The bench starts the nodes itself (`bench.nodes`): N followers, then the leader, on loopback,
over a link that drops whole messages (`--link ideal,drop=0.05`, seeded). While the mission flies
it injects, at seeded random times, follower faults of three kinds: SIGKILL (and a fresh process
a moment later), SIGSTOP (SIGCONT a few seconds later) and a restart (SIGTERM, then a fresh
process); every kind at least once (one not yet injected is due at once when the restarted
leader has two frames per such kind left to fly). Once the leader has written a third of the
frames it is killed (SIGKILL) while the followers keep running, and started again with the same
command (as a supervisor would), into a fresh output folder: it flies the mission again from
frame 0 with the options every node agreed on (the followers check that frame N flies over scene
first-scene + N, so a leader cannot resume at a later scene alone).

Figures: faults injected by kind (and the messages the link dropped, as the nodes that wrote a
report counted them), frames flown, fused, degraded and lost (a scene of the mission with no
fused frame, over both leader runs), the frames of the restarted leader with at least one
follower result (the swarm recovers from the restart), node crashes (a process that exited on
its own with an error, with the exception its log ends with), and processes left behind after
the bench stopped the swarm, and when each fault came. Must hold: every fault kind injected,
every scene fused (degraded where a fault needs it), no frame lost, results again after the
leader restart, no crash, nothing left behind.
"""

from __future__ import annotations

import random
import signal
import time
from pathlib import Path

from bench import nodes
from bench.harness import FigureMismatch, Options, markdown_table

NAME = "chaos"
TITLE = "Chaos: process faults and a lossy link during a mission"

FRAMES, QUICK_FRAMES = 40, 16
FOLLOWERS, QUICK_FOLLOWERS = 3, 2
LINK = "ideal,drop=0.05"
SEED = 13
#: Seconds between follower faults (uniform).
FAULT_GAP_S, QUICK_FAULT_GAP_S = (4.0, 9.0), (3.0, 6.0)
#: A SIGSTOPped follower gets SIGCONT this many seconds later; a killed one restarts after this.
STOP_S = (1.0, 4.0)
RESTART_AFTER_S = (0.5, 2.0)
#: The leader is killed once it has written this share of the frames.
LEADER_KILL_SHARE = 1 / 3
#: Wall waits of the nodes: a frame whose result a fault took is degraded after DEADLINE_MS.
DEADLINE_MS = 8000
PEER_WAIT_MS = 3000
LEADER_WAIT_S = 60
#: The bench gives up on a mission after this long (a stall is a failed figure, not a hang).
MISSION_LIMIT_S, QUICK_MISSION_LIMIT_S = 1500, 420
FOLLOWER_FAULTS = ("follower_sigkill", "follower_sigstop", "follower_restart")
#: Every fault the bench injects, as its record counts them.
FAULT_KINDS = (*FOLLOWER_FAULTS, "leader_kill_restart")
#: A kind not yet injected is due at once when the restarted leader has this many frames per such
#: kind left to fly, so that a short or fast mission still sees every kind.
FRAMES_LEFT_PER_PLANNED_FAULT = 2
POLL_S = 0.2
_STOPPED = nodes.STOPPED_EXITS


class _Swarm:
    """The processes of one chaos mission and the faults done to them."""

    def __init__(self, out: Path, common: list[str], endpoint: str, followers: int, frames: int):
        self.out, self.common, self.endpoint = out, common, endpoint
        self.followers, self.frames = followers, frames
        self.incarnation = {i: 0 for i in range(1, followers + 1)}
        self.follower: dict[int, nodes.NodeProcess] = {}
        self.retired: list[nodes.NodeProcess] = []
        self.leaders: list[tuple[nodes.NodeProcess, Path, int]] = []  # (process, out dir, first scene)
        self.crashes: list[dict] = []

    def start_follower(self, i: int) -> None:
        self.incarnation[i] += 1
        run = self.incarnation[i]
        report = self.out / f"follower-{i}-run{run}.json"
        node = nodes.NodeProcess(f"follower-{i}-run{run}", nodes.node_command(
            "follower", "--id", str(i), "--connect", self.endpoint, "--listen", "tcp/127.0.0.1:0",
            "--report", str(report), "--peer-wait-ms", str(PEER_WAIT_MS), *self.common),
            self.out / "logs" / f"follower-{i}-run{run}.log")
        self.follower[i] = node.start()

    def retire(self, i: int) -> None:
        self.retired.append(self.follower.pop(i))

    def start_leader(self, frames: int, first_scene: int) -> None:
        run = len(self.leaders) + 1
        out_dir = self.out / f"leader-run{run}"
        node = nodes.NodeProcess(f"leader-run{run}", nodes.node_command(
            "leader", "--frames", str(frames), "--out", str(out_dir),
            "--listen", self.endpoint, "--quiet", "--no-pictures", "--first-scene", str(first_scene),
            "--deadline-ms", str(DEADLINE_MS), "--peer-wait-ms", str(PEER_WAIT_MS), "--wait-s", str(LEADER_WAIT_S),
            *self.common), self.out / "logs" / f"leader-run{run}.log")
        self.leaders.append((node.start(), out_dir, first_scene))

    @property
    def leader(self) -> nodes.NodeProcess:
        return self.leaders[-1][0]

    def records(self) -> list[dict]:
        return [record for _, out_dir, _ in self.leaders for record in nodes.read_records(out_dir / "frames.jsonl")]

    def note_crash(self, node: nodes.NodeProcess) -> None:
        self.crashes.append({"node": node.name, "exit": node.returncode, "after_s": round(time.monotonic() -
                                                                                          node.started_s, 1),
                             "exceptions": nodes.crash_lines(node.log_path), "log": str(node.log_path)})

    def every_process(self) -> list[nodes.NodeProcess]:
        return [*self.retired, *self.follower.values(), *(leader for leader, _, _ in self.leaders)]


def fault_due(gap_over: bool, kinds_left: int, frames_left: int | None) -> bool:
    """Whether a follower fault is due now.

    gap_over: the random gap since the last fault has passed; kinds_left: the kinds not yet
    injected; frames_left: the frames the restarted leader has still to fly (None before the
    leader restart, when the mission still has all of them ahead). No fault on the last frame
    (nothing would be left to recover into); a missing kind comes at once when frames run short.
    """
    if frames_left is None:
        return gap_over
    if frames_left <= 1:
        return False
    return gap_over or (kinds_left > 0 and frames_left <= FRAMES_LEFT_PER_PLANNED_FAULT * kinds_left)


def _fly(swarm: _Swarm, rng: random.Random, gap_s: tuple[float, float], limit_s: float) -> dict:
    """Fly the mission under faults; the faults injected and how the mission ended."""
    faults = dict.fromkeys(FAULT_KINDS, 0)
    timeline: list[dict] = []  # every fault: seconds after the start, its kind, the follower
    plan = rng.sample(FOLLOWER_FAULTS, len(FOLLOWER_FAULTS))  # every kind once, then at random
    due: list[tuple[float, str, int]] = []  # (time, action, follower)
    kill_at = max(1, int(swarm.frames * LEADER_KILL_SHARE))
    started = time.monotonic()
    next_fault = started + rng.uniform(*gap_s) + 10.0  # the nodes load their models first
    for i in range(1, swarm.followers + 1):
        swarm.start_follower(i)
    swarm.start_leader(swarm.frames, 0)
    ended, stalled = None, False
    while ended is None:
        now = time.monotonic()
        if now - started > limit_s:
            stalled = True
            break
        leader = swarm.leader
        if not leader.alive():
            ended = leader.returncode
            if leader.crashed():
                swarm.note_crash(leader)
            break
        if faults["leader_kill_restart"] == 0 and len(swarm.records()) >= kill_at:
            leader.kill_group()
            time.sleep(rng.uniform(*RESTART_AFTER_S))
            swarm.start_leader(swarm.frames, 0)
            faults["leader_kill_restart"] += 1
            timeline.append({"after_s": round(now - started, 1), "fault": "leader_kill_restart"})
        for entry in [d for d in due if d[0] <= now]:
            due.remove(entry)
            _, action, i = entry
            if action == "cont":
                swarm.follower[i].signal(signal.SIGCONT)
            elif action == "start":
                swarm.start_follower(i)
        for i, node in list(swarm.follower.items()):
            if node.returncode is not None and not node.expected_exit:
                swarm.note_crash(node)  # exited on its own: a crash whatever the code
                node.close_log()
                swarm.retire(i)
                swarm.start_follower(i)
        busy = {i for _, _, i in due}
        ready = [i for i, node in swarm.follower.items() if node.alive() and not node.stopped and i not in busy]
        flown_now = len(nodes.read_records(swarm.leaders[-1][1] / "frames.jsonl"))
        frames_left = swarm.frames - flown_now if faults["leader_kill_restart"] else None
        if ready and fault_due(now >= next_fault, len(plan), frames_left):
            kind = plan.pop(0) if plan else rng.choice(FOLLOWER_FAULTS)
            i = rng.choice(ready)
            node = swarm.follower[i]
            if kind == "follower_sigkill":
                node.kill_group()
                node.close_log()
                swarm.retire(i)
                due.append((now + rng.uniform(*RESTART_AFTER_S), "start", i))
            elif kind == "follower_sigstop":
                node.signal(signal.SIGSTOP)
                due.append((now + rng.uniform(*STOP_S), "cont", i))
            else:
                code = node.stop()
                if code not in _STOPPED:
                    swarm.note_crash(node)  # SIGTERM must end a follower cleanly
                swarm.retire(i)
                swarm.start_follower(i)
            faults[kind] += 1
            timeline.append({"after_s": round(now - started, 1), "fault": kind, "follower": i})
            next_fault = time.monotonic() + rng.uniform(*gap_s)
        time.sleep(POLL_S)
    for _, action, i in due:
        if action == "cont":
            swarm.follower[i].signal(signal.SIGCONT)
    return {"faults": faults, "timeline": timeline, "leader_exit": ended, "stalled": stalled,
            "wall_s": round(time.monotonic() - started, 1)}


def _summed_rejections(reports: list[dict]) -> dict:
    """The followers' `rejected` counts ({kind: {reason: n}}), summed."""
    total: dict[str, dict[str, int]] = {}
    for report in reports:
        for kind, reasons in report.get("rejected", {}).items():
            for reason, n in reasons.items():
                total.setdefault(kind, {})[reason] = total.get(kind, {}).get(reason, 0) + n
    return total


def measure(options: Options) -> dict:
    from skyseg_edge.transport import free_loopback_ports, loopback_endpoint

    frames = options.pick("frames", FRAMES, QUICK_FRAMES)
    (followers,) = options.pick("followers", (FOLLOWERS,), (QUICK_FOLLOWERS,))[:1]
    out = options.runs_dir / NAME
    out.mkdir(parents=True, exist_ok=True)
    dataset = nodes.small_world(options.runs_dir / "scenes-small", frames)
    common = nodes.mission_args(options, dataset=dataset, scene_cache=options.runs_dir / "scenes-small",
                                link=LINK, link_seed=SEED, extra=("--followers", str(followers)))
    endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    swarm = _Swarm(out, common, endpoint, followers, frames)
    rng = random.Random(SEED)
    try:
        flown = _fly(swarm, rng, QUICK_FAULT_GAP_S if options.quick else FAULT_GAP_S,
                     QUICK_MISSION_LIMIT_S if options.quick else MISSION_LIMIT_S)
    finally:
        stop_codes = {}
        for node in swarm.every_process():
            if node.alive():
                stop_codes[node.name] = node.stop()
            node.close_log()
    for node in swarm.every_process():
        if node.name in stop_codes and stop_codes[node.name] not in _STOPPED:
            swarm.note_crash(node)
    time.sleep(0.5)
    left = nodes.kill_left_behind(str(out))

    records = swarm.records()
    fused_hw = [600, 800]
    scenes = {record["scene_index"] for record in records if record.get("fused_shape") == fused_hw}
    lost = sorted(set(range(frames)) - scenes)
    reports = [r for r in (nodes.read_json(p) for p in sorted(out.glob("follower-*-run*.json"))) if r]
    leader_reports = [r for r in (nodes.read_json(d / "leader.json") for _, d, _ in swarm.leaders) if r]
    last_status = nodes.read_json(swarm.leaders[-1][1] / "status.json") or {}
    faults = dict(flown["faults"])
    faults["link_drops_counted"] = nodes.lost_on_link(reports + leader_reports)
    result = {
        "frames_planned": frames,
        "followers": followers,
        "link": LINK,
        "link_seed": SEED,
        "deadline_ms": DEADLINE_MS,
        "faults": faults,
        "fault_timeline": flown["timeline"],
        "frames_flown": len(records),
        "frames_fused": len(scenes),
        "frames_degraded": sum(1 for record in records if record["degraded"]),
        "frames_lost": len(lost),
        "lost_scenes": lost,
        "restarted_leader_frames_with_results": sum(
            1 for r in nodes.read_records(swarm.leaders[-1][1] / "frames.jsonl") if any(c["arrived"] for c in r["cells"]))
        if len(swarm.leaders) > 1 else None,
        "leader_runs": [{"first_scene": first, "frames": len(nodes.read_records(d / "frames.jsonl")),
                         "degraded": sum(r["degraded"] for r in nodes.read_records(d / "frames.jsonl")),
                         "exit": leader.returncode, "out": str(d)} for leader, d, first in swarm.leaders],
        "final_leader_state": last_status.get("state"),
        "stale_requests": sum(report.get("stale_requests", 0) for report in reports),
        "rejected_by_followers": _summed_rejections(reports),
        "node_crashes": len(swarm.crashes),
        "crashes": swarm.crashes,
        "stop_exit_codes": stop_codes,
        "processes_left_behind": len(left),
        "left_behind": [cmd[:200] for _, cmd in left],
        "mission_completed": flown["leader_exit"] == 0 and not flown["stalled"] and last_status.get("state") == "done",
        "stalled": flown["stalled"],
        "wall_s": flown["wall_s"],
        "run_dir": str(out),
    }
    failed = [name for name, bad in (
        ("a fault kind never injected", not all(faults[kind] for kind in FAULT_KINDS)),
        ("frames lost", result["frames_lost"] != 0),
        ("frames not fused", result["frames_fused"] != frames),
        ("node crashes", result["node_crashes"] != 0),
        ("processes left behind", result["processes_left_behind"] != 0),
        ("mission not completed", not result["mission_completed"]),
        ("no follower result after the leader restart", not result["restarted_leader_frames_with_results"]),
    ) if bad]
    result["checks_failed"] = failed
    if failed:
        raise FigureMismatch(f"chaos: {', '.join(failed)}; see {out}", result)
    return result


def markdown(result: dict) -> str:
    faults = result["faults"]
    rows = [[kind, faults[kind]] for kind in FAULT_KINDS]
    drops = faults["link_drops_counted"]
    rows.append(["messages dropped by the link (counted by the nodes that wrote a report)",
                 f"{sum(drops.values())}" + (f" ({', '.join(f'{k} {n}' for k, n in drops.items())})" if drops else "")])
    frames = [["planned", result["frames_planned"]], ["flown", result["frames_flown"]],
              ["fused", result["frames_fused"]], ["degraded", result["frames_degraded"]],
              ["lost", result["frames_lost"]],
              ["frames of the restarted leader with a follower result", result["restarted_leader_frames_with_results"]],
              ["node crashes", result["node_crashes"]],
              ["processes left behind", result["processes_left_behind"]],
              ["stale requests dropped by followers", result["stale_requests"]],
              ["messages the followers rejected (reports written)",
               ", ".join(f"{kind} {reason} {n}" for kind, reasons in result["rejected_by_followers"].items()
                         for reason, n in reasons.items()) or "0"]]
    runs = [[f"leader run {n}", run["first_scene"], run["frames"], run["degraded"], run["exit"]]
            for n, run in enumerate(result["leader_runs"], 1)]
    crashes = "".join(f"\n- {c['node']} (exit {c['exit']}, {c['after_s']} s): {'; '.join(c['exceptions']) or 'no traceback'}"
                      for c in result["crashes"])
    verdict = "all checks passed" if not result["checks_failed"] else "FAILED: " + ", ".join(result["checks_failed"])
    return "\n\n".join([
        f"{result['followers']} followers, {result['frames_planned']} frames, link `{result['link']}` "
        f"(seed {result['link_seed']}), deadline {result['deadline_ms']} ms; {result['wall_s']} s. {verdict}.",
        markdown_table(["fault", "injected"], rows),
        markdown_table(["frames", "count"], frames),
        markdown_table(["leader", "first scene", "frames", "degraded", "exit"], runs),
        ("Crashes:" + crashes) if crashes else "No node crashed.",
    ])
