"""The local swarm: a leader and N followers as child processes on this machine.

The launcher never opens a Zenoh session itself; it starts every UAV with subprocess (never a
fork of a process that has one), gives each its share of the cores, points the followers at the
leader's loopback endpoint, and watches the mission through the leader's `status.json` and
`frames.jsonl`. When the leader is done it stops the followers (SIGTERM: they close their
sessions and write their reports), merges every node's counters into `summary.json`, and prints
the summary. Ctrl-C stops every child; none is left behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skyseg_edge.emulation import CpuShare, spread_processes, thread_environment
from skyseg_edge.nodes.records import summarise
from skyseg_edge.progress import Progress
from skyseg_edge.transport import FOLLOWER, LEADER
from skyseg_edge.transport.options import LocalSwarmEndpoints

#: How long a child gets to close its session after SIGTERM before it is killed.
STOP_GRACE_S = 10.0
POLL_S = 0.2


@dataclass
class Child:
    name: str
    process: subprocess.Popen
    log_path: Path
    log_file: object = field(repr=False)


@dataclass
class SwarmPlan:
    """Everything the launcher needs: the children's shared arguments and the mission size."""

    followers: int
    frames: int
    out_dir: Path
    shared_args: list[str]
    leader_args: list[str]
    follower_args: list[str]
    cores: tuple[int, ...] | None = None
    threads: int | None = None


def _node_command(role: str, args: list[str]) -> list[str]:
    return [sys.executable, "-m", "skyseg_edge", role, *args]


def _share_args(share: CpuShare, threads: int | None) -> list[str]:
    args = ["--threads", str(threads or share.threads)]
    if share.cores:
        args += ["--cores", share.to_argument()]
    return args


class SwarmLauncher:
    def __init__(self, plan: SwarmPlan):
        self.plan = plan
        self.children: list[Child] = []
        self.endpoints = LocalSwarmEndpoints()

    def _start(self, name: str, role: str, args: list[str], share: CpuShare) -> Child:
        logs = self.plan.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        log_path = logs / f"{name}.log"
        log_file = open(log_path, "w", encoding="utf-8")
        env = {**os.environ, **thread_environment(self.plan.threads or share.threads), "PYTHONUNBUFFERED": "1"}
        process = subprocess.Popen(_node_command(role, args + _share_args(share, self.plan.threads)),
                                   stdout=log_file, stderr=subprocess.STDOUT, env=env,
                                   start_new_session=True)
        child = Child(name, process, log_path, log_file)
        self.children.append(child)
        return child

    def start(self) -> Child:
        """Start the followers, then the leader; returns the leader."""
        plan = self.plan
        shares = spread_processes(plan.followers + 1, plan.cores)
        for follower_id in range(1, plan.followers + 1):
            report = plan.out_dir / f"follower-{follower_id}.json"
            report.unlink(missing_ok=True)
            self._start(f"follower-{follower_id}", "follower", [
                "--id", str(follower_id), "--report", str(report),
                *self.endpoints.arguments(FOLLOWER),
                *plan.shared_args, *plan.follower_args,
            ], shares[follower_id])
        return self._start("leader", "leader", [
            "--frames", str(plan.frames), "--out", str(plan.out_dir),
            *self.endpoints.arguments(LEADER), "--quiet", *plan.shared_args, *plan.leader_args,
        ], shares[0])

    def _status(self) -> dict:
        try:
            return json.loads((self.plan.out_dir / "status.json").read_text())
        except (OSError, ValueError):
            return {}

    def _frames_done(self) -> list[dict]:
        path = self.plan.out_dir / "frames.jsonl"
        if not path.exists():
            return []
        records = []
        for line in path.read_text().splitlines():
            try:
                records.append(json.loads(line))
            except ValueError:
                break  # a line being written
        return records

    def watch(self, leader: Child, show_progress: bool) -> int:
        """Follow the mission until the leader exits; its exit code."""
        with Progress(self.plan.frames, "swarm", enabled=show_progress) as bar:
            while leader.process.poll() is None:
                status = self._status()
                records = self._frames_done()
                if len(records) > bar.count:
                    last = records[-1]
                    bar.update(len(records) - bar.count, alive=f"{len(last['followers_alive'])}/{self.plan.followers}",
                               mIoU=last["miou"], degraded=sum(r["degraded"] for r in records))
                elif status.get("state") == "waiting":
                    bar.set(alive=f"{len(status['alive'])}/{status['expected']}")
                dead = [c.name for c in self.children[:-1] if c.process.poll() is not None]
                if dead:
                    bar.set(lost=",".join(dead))
                time.sleep(POLL_S)
            records = self._frames_done()
            if len(records) > bar.count:
                bar.update(len(records) - bar.count)
        return leader.process.returncode

    def stop(self) -> None:
        """SIGTERM every child still running, wait, then SIGKILL the ones that did not stop."""
        for child in self.children:
            if child.process.poll() is None:
                child.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for child in self.children:
            remaining = max(0.1, deadline - time.monotonic())
            try:
                child.process.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                os.killpg(child.process.pid, signal.SIGKILL)
                child.process.wait()
            child.log_file.close()

    def summary(self) -> dict:
        """summary.json from the leader's records and report and every follower's report."""
        out = self.plan.out_dir
        leader_report = json.loads((out / "leader.json").read_text())
        follower_reports = []
        for follower_id in range(1, self.plan.followers + 1):
            path = out / f"follower-{follower_id}.json"
            if path.exists():
                follower_reports.append(json.loads(path.read_text()))
        summary = summarise(
            self._frames_done(), followers=self.plan.followers, leader_counters=leader_report,
            follower_counters=follower_reports, confusion=np.array(leader_report["confusion"]),
            class_names=tuple(leader_report["class_names"]), fused_hw=tuple(leader_report["fused_hw"]),
            extra={"config": leader_report["config"],
                   "follower_reports": [r["node"] for r in follower_reports]},
        )
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        return summary


def run_swarm(plan: SwarmPlan, *, show_progress: bool = True) -> tuple[int, dict | None]:
    """Fly one mission with a local swarm; (exit code, summary or None)."""
    plan.out_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("frames.jsonl", "status.json", "summary.json", "leader.json"):
        (plan.out_dir / stale).unlink(missing_ok=True)
    launcher = SwarmLauncher(plan)
    interrupted = False
    try:
        leader = launcher.start()
        code = launcher.watch(leader, show_progress)
    except KeyboardInterrupt:
        interrupted = True
        code = 130
    finally:
        launcher.stop()
    if interrupted or code != 0 or not (plan.out_dir / "leader.json").exists():
        return code or 1, None
    return 0, launcher.summary()


def format_summary(summary: dict) -> str:
    """The summary as a Markdown table for the terminal."""
    lines = [
        f"frames {summary['frames']}  complete {summary['frames_complete']}  degraded {summary['frames_degraded']}  "
        f"followers {summary['followers']}  fused {summary['fused_shape'][1]}x{summary['fused_shape'][0]}"
        + (f"  mIoU {summary['miou']:.2f}%" if "miou" in summary else ""),
        "",
        "| message | messages | data bytes | payload bytes |",
        "| --- | ---: | ---: | ---: |",
    ]
    for kind, tally in summary["bytes"].items():
        lines.append(f"| {kind} | {tally['messages']} | {tally['data_bytes']:,} | {tally['payload_bytes']:,} |")
    per = summary["bytes_per_follower_per_frame"]
    lines += ["", f"per follower per frame: result {per['result']:,} B, BN stats {per['bnstats']:,} B", "",
              "| stage | wall p50 ms | wall p95 ms | device p50 ms | device p95 ms |",
              "| --- | ---: | ---: | ---: | ---: |"]
    for stage, stats in summary["latency_ms"].items():
        lines.append(f"| {stage} | {stats['p50']:.1f} | {stats['p95']:.1f} | "
                     f"{stats['device_p50']:.1f} | {stats['device_p95']:.1f} |")
    overruns = summary["overruns"]
    if overruns["frames"]:
        stages = ", ".join(f"{stage} {count}" for stage, count in overruns["per_stage"].items())
        lines += ["", f"the host overran its device time in {overruns['frames']} of {summary['frames']} frames "
                      f"({stages}); the wall clock fell {overruns['wall_behind_device_ms']:.0f} ms behind the device "
                      f"clock. To keep real time: fewer processes per core (--cores), or a slower --device profile."]
    return "\n".join(lines)
