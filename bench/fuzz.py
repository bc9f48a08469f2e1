"""Fuzz: an outsider puts mutated real messages on every data key while a mission flies.

The bench starts the nodes itself (`bench.nodes`; N followers, then the leader, on loopback) and,
once the leader flies, `python -m bench.fuzz_injector`: a raw Zenoh session on the swarm's domain
(multicast scouting off, loopback only) that learns the current frame, cells, participants and
BN layout from the swarm's own traffic and puts at least PER_KIND mutations of real messages
(`skyseg_edge.protocol` messages with one field, the header or the bytes changed; see the
injector's docstring) on each key kind: patch requests to every follower, results to the
leader, BN statistics to every follower. A node that dies on its own is a crash: its exception is
read from its log and, for a follower, a fresh process takes its place, so the mission and the
fuzzing go on and further crashes can show.

Figures: inputs tried per key kind (and per mutation), node crashes with their exceptions,
mission completed (the leader flew every frame and exited 0), frames flown, degraded and lost,
and each node's refusals from its report: `malformed` and `dropped` per key kind, `rejected`
({kind: {reason: count}}) where the nodes count it, `stale_requests`. Must hold: no crash, the
mission completed, no frame lost, every kind tried PER_KIND times, nothing left behind.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from bench import nodes
from bench.harness import FigureMismatch, Options, markdown_table

NAME = "fuzz"
TITLE = "Fuzz: mutated messages from an outsider during a mission"

FRAMES, QUICK_FRAMES = 100, 20
FOLLOWERS, QUICK_FOLLOWERS = 3, 2
PER_KIND, QUICK_PER_KIND = 10_000, 1_000
#: Puts per second of the injector, all kinds together.
RATE, QUICK_RATE = 1000.0, 1000.0
SEED = 29
SWARM = "skyseg"
DEADLINE_MS = 8000
PEER_WAIT_MS = 3000
#: A follower that crashed more often than this is not started again.
MAX_RESTARTS = 10
MISSION_LIMIT_S, QUICK_MISSION_LIMIT_S = 1500, 400
POLL_S = 0.2
KINDS = ("patch", "result", "bnstats")


def measure(options: Options) -> dict:
    from skyseg_edge.transport import free_loopback_ports, loopback_endpoint

    frames = options.pick("frames", FRAMES, QUICK_FRAMES)
    (followers,) = options.pick("followers", (FOLLOWERS,), (QUICK_FOLLOWERS,))[:1]
    per_kind = QUICK_PER_KIND if options.quick else PER_KIND
    out = options.runs_dir / NAME
    out.mkdir(parents=True, exist_ok=True)
    cache = options.runs_dir / "scenes-small"
    dataset = nodes.small_world(cache, frames)
    common = nodes.mission_args(options, dataset=dataset, scene_cache=cache, extra=("--swarm", SWARM, "--followers", str(followers)))
    endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    runs = {i: 0 for i in range(1, followers + 1)}
    followers_now: dict[int, nodes.NodeProcess] = {}
    every: list[nodes.NodeProcess] = []
    crashes: list[dict] = []

    def start_follower(i: int) -> None:
        runs[i] += 1
        name = f"follower-{i}-run{runs[i]}"
        node = nodes.NodeProcess(name, nodes.node_command(
            "follower", "--id", str(i), "--connect", endpoint, "--listen", "tcp/127.0.0.1:0",
            "--report", str(out / f"{name}.json"), "--peer-wait-ms", str(PEER_WAIT_MS), *common),
            out / "logs" / f"{name}.log").start()
        followers_now[i] = node
        every.append(node)

    def note(node: nodes.NodeProcess) -> None:
        crashes.append({"node": node.name, "exit": node.returncode,
                        "after_s": round(time.monotonic() - node.started_s, 1),
                        "exceptions": nodes.crash_lines(node.log_path), "log": str(node.log_path)})

    for i in range(1, followers + 1):
        start_follower(i)
    leader_out = out / "leader"
    leader = nodes.NodeProcess("leader", nodes.node_command(
        "leader", "--frames", str(frames), "--out", str(leader_out),
        "--listen", endpoint, "--quiet", "--no-pictures", "--deadline-ms", str(DEADLINE_MS),
        "--peer-wait-ms", str(PEER_WAIT_MS), *common), out / "logs" / "leader.log").start()
    every.append(leader)
    stop_file = out / "injector.stop"
    stop_file.unlink(missing_ok=True)
    injector_report = out / "injector.json"
    injector = nodes.NodeProcess("injector", [
        sys.executable, "-m", "bench.fuzz_injector", "--swarm", SWARM, "--endpoint", endpoint,
        "--followers", str(followers), "--per-kind", str(per_kind), "--seed", str(SEED),
        "--report", str(injector_report), "--stop-file", str(stop_file),
        "--rate", str(QUICK_RATE if options.quick else RATE), "--frames-file", str(leader_out / "frames.jsonl"),
        "--frames", str(frames)], out / "logs" / "injector.log")
    limit_s = QUICK_MISSION_LIMIT_S if options.quick else MISSION_LIMIT_S
    started = time.monotonic()
    stalled = False
    try:
        nodes.wait_until(lambda: (nodes.read_json(leader_out / "status.json") or {}).get("state") in ("flying", "done",
                                                                                                      "failed"),
                         240, "the leader to fly", abort=lambda: None if leader.alive() else "the leader exited")
        injector.start()
        while leader.alive():
            if time.monotonic() - started > limit_s:
                stalled = True
                break
            for i, node in list(followers_now.items()):
                if node.returncode is not None and not node.expected_exit:
                    note(node)
                    node.close_log()
                    if runs[i] <= MAX_RESTARTS:
                        start_follower(i)
                    else:
                        del followers_now[i]
            time.sleep(POLL_S)
        if leader.crashed():
            note(leader)
    finally:
        stop_file.touch()
        if injector.process is not None:
            try:
                injector.process.wait(timeout=30)
            except Exception:
                injector.kill_group()
            injector.close_log()
        stop_codes = {node.name: node.stop() for node in every if node.alive()}
        for node in every:
            node.close_log()
    for name, code in stop_codes.items():
        if code not in nodes.STOPPED_EXITS:
            crashes.append({"node": name, "exit": code, "after_s": None, "exceptions": [], "log": "stopped by the bench"})
    time.sleep(0.5)
    left = nodes.kill_left_behind(str(out))

    records = nodes.read_records(leader_out / "frames.jsonl")
    status = nodes.read_json(leader_out / "status.json") or {}
    fuzzed = nodes.read_json(injector_report) or {"tried": {}, "by_mutation": {}, "real_messages_seen": {}}
    refusals = {"leader": nodes.rejection_counts(nodes.read_json(leader_out / "leader.json"))}
    for node in every:
        if node.name.startswith("follower-"):
            report = nodes.read_json(out / f"{node.name}.json")
            refusals[node.name] = nodes.rejection_counts(report) if report else "no report (crashed or killed)"
    result = {
        "frames_planned": frames,
        "followers": followers,
        "per_kind_target": per_kind,
        "inputs_tried": {kind: fuzzed["tried"].get(kind, 0) for kind in KINDS},
        "inputs_by_mutation": fuzzed["by_mutation"],
        "real_messages_seen_by_injector": fuzzed.get("real_messages_seen", {}),
        "injector_wall_s": fuzzed.get("wall_s"),
        "injector_exit": injector.returncode,
        "node_crashes": len(crashes),
        "crashes": crashes,
        "distinct_crash_exceptions": sorted({line for c in crashes for line in c["exceptions"]}),
        "mission_completed": leader.returncode == 0 and status.get("state") == "done" and not stalled,
        "leader_exit": leader.returncode,
        "leader_state": status.get("state"),
        "stalled": stalled,
        "frames_flown": len(records),
        "frames_degraded": sum(r["degraded"] for r in records),
        "frames_lost": frames - len({r["scene_index"] for r in records}),
        "late_results": sum(r["late_results"] for r in records),
        "refusals": refusals,
        "processes_left_behind": len(left),
        "left_behind": [cmd[:200] for _, cmd in left],
        "wall_s": round(time.monotonic() - started, 1),
        "run_dir": str(out),
    }
    failed = [name for name, bad in (
        ("node crashes", bool(crashes)),
        ("mission not completed", not result["mission_completed"]),
        ("frames lost", result["frames_lost"] != 0),
        ("inputs below target", any(n < per_kind for n in result["inputs_tried"].values())),
        ("processes left behind", bool(left)),
    ) if bad]
    result["checks_failed"] = failed
    if failed:
        raise FigureMismatch(f"fuzz: {', '.join(failed)}; see {out}", result)
    return result


def _counts(value) -> str:
    if not isinstance(value, dict):
        return str(value)
    parts = []
    for field in ("malformed", "dropped"):
        tallies = value.get(field, {})
        parts.append(f"{field} " + (", ".join(f"{k} {n:,}" for k, n in tallies.items()) or "0"))
    if "rejected" in value:
        rejected = value["rejected"]
        parts.append("rejected " + "; ".join(f"{kind}: " + ", ".join(f"{reason} {n:,}" for reason, n in reasons.items())
                                             for kind, reasons in rejected.items()))
    if "stale_requests" in value:
        parts.append(f"stale requests {value['stale_requests']:,}")
    return "; ".join(parts)


def markdown(result: dict) -> str:
    verdict = "all checks passed" if not result["checks_failed"] else "FAILED: " + ", ".join(result["checks_failed"])
    tried = [[kind, f"{result['inputs_tried'][kind]:,}", f"{result['per_kind_target']:,}"] for kind in KINDS]
    mission = [["mission completed", "yes" if result["mission_completed"] else "**no**"],
               ["frames flown", result["frames_flown"]], ["frames degraded", result["frames_degraded"]],
               ["frames lost", result["frames_lost"]], ["late results", result["late_results"]],
               ["node crashes", result["node_crashes"]], ["processes left behind", result["processes_left_behind"]]]
    refusals = [[node, _counts(value)] for node, value in result["refusals"].items()]
    crashes = "".join(f"\n- {c['node']} (exit {c['exit']}, after {c['after_s']} s): "
                      f"{'; '.join(c['exceptions']) or 'no traceback in its log'}" for c in result["crashes"])
    return "\n\n".join([
        f"{result['followers']} followers, {result['frames_planned']} frames; {result['wall_s']} s. {verdict}.",
        markdown_table(["key kind", "inputs tried", "target"], tried),
        markdown_table(["mission", "value"], mission),
        markdown_table(["node", "refusals in its report"], refusals, right=set()),
        ("Crashes:" + crashes) if crashes else "No node crashed.",
    ])
