"""The local swarm: a leader and N followers as child processes on this machine.

The launcher never opens a Zenoh session itself; it starts every UAV with subprocess (never a
fork of a process that has one), gives each its share of the cores, points the followers at the
leader's loopback endpoint, and watches the mission through the leader's `status.json` and
`frames.jsonl`. When the leader is done (it has asked the followers for their counters and
written `summary.json` with them) it stops the followers (SIGTERM: they close their sessions and
write their reports) and prints the summary.

No child outlives the launcher: SIGINT, SIGTERM and SIGHUP stop every child (SIGTERM, then
SIGKILL after `STOP_GRACE_S`; `nodes/interrupts.py`), and every child watches the launcher's
lifeline (`nodes/lifeline.py`), so even a SIGKILL of the launcher ends them. A child that dies
before the mission flies (a checkpoint it cannot load, a port in use) stops the swarm at once
with that child's error line. Whatever ends the mission, `status.json` ends as `done` or
`failed` with the reason: the launcher writes `failed` if the leader could not.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from skyseg_edge.certs import issue_swarm
from skyseg_edge.emulation import CpuShare, spread_processes, thread_environment
from skyseg_edge.nodes.interrupts import Interrupted, StopSignals
from skyseg_edge.nodes.lifeline import Lifeline
from skyseg_edge.nodes.records import FRAME_LOG, FrameLogTail, trim_frame_log
from skyseg_edge.progress import Progress
from skyseg_edge.recording import follower_recording_path
from skyseg_edge.status import read_status, settle_status
from skyseg_edge.transport import FOLLOWER, LEADER
from skyseg_edge.transport.config import ENV_SECURE
from skyseg_edge.transport.options import LocalSwarmEndpoints

#: Seconds a child gets after SIGTERM, when the swarm is stopped (a signal, a failed child),
#: before it is killed: the launcher and every node are gone within about 2 s of the signal.
STOP_GRACE_S = 1.5
#: Seconds the followers get after SIGTERM once the leader is done, to finish the step they are
#: in and write their reports; a stop signal to the launcher cuts it to `STOP_GRACE_S`.
FINISH_GRACE_S = 10.0
#: Seconds between two looks at the mission's files and the children.
POLL_S = 0.2
#: The leader's states that mean it is past waiting for its followers.
FLYING_STATES = ("flying", "done", "failed")


#: Where a secure run's identities are issued, in its output folder.
CERTS_FOLDER = "certs"


@dataclass
class Child:
    name: str
    process: subprocess.Popen
    log_path: Path
    log_file: object = field(repr=False)


class ChildFailed(Exception):
    """A child died before the mission flew; the message is its error line."""

    def __init__(self, child: Child):
        self.child = child
        super().__init__(f"{child.name} {exit_description(child.process.returncode)} before the mission flew"
                         + (f": {error_line(child)}" if child.process.returncode > 0 else ""))


def exit_description(returncode: int | None) -> str:
    """'exited with code 1', 'was killed by SIGKILL', 'is running'."""
    if returncode is None:
        return "is running"
    if returncode < 0:
        try:
            return f"was killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"was killed by signal {-returncode}"
    return f"exited with code {returncode}"


def error_line(child: Child) -> str:
    """The child's own one-line error from its log (`error: ...`), else its last line."""
    try:
        lines = [line.strip() for line in child.log_path.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        lines = []
    errors = [line for line in lines if line.startswith("error:")]
    if errors:
        return errors[-1].removeprefix("error:").strip()
    return lines[-1] if lines else f"nothing in its log ({child.log_path})"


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
    #: Under `--pace realtime` the progress bar counts the frames where the host overran.
    realtime: bool = False
    #: Mutual TLS between the children, with identities issued for this run (`CERTS_FOLDER`).
    secure: bool = False
    swarm: str = "skyseg"
    #: `--record FILE.mcap`: the leader records there, follower N to `follower_recording_path`.
    record: str | None = None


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
        self.endpoints = LocalSwarmEndpoints(secure=plan.secure)
        self.lifeline = Lifeline()

    def _start(self, name: str, role: str, args: list[str], share: CpuShare) -> Child:
        logs = self.plan.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        log_path = logs / f"{name}.log"
        log_file = open(log_path, "w", encoding="utf-8")
        # The launcher decides the children's security (its own CA, or --insecure), not the shell.
        inherited = {key: value for key, value in os.environ.items() if key != ENV_SECURE}
        env = {**inherited, **thread_environment(self.plan.threads or share.threads), "PYTHONUNBUFFERED": "1",
               **self.lifeline.environment()}
        process = subprocess.Popen(_node_command(role, args + _share_args(share, self.plan.threads)),
                                   stdout=log_file, stderr=subprocess.STDOUT, env=env,
                                   start_new_session=True, pass_fds=self.lifeline.pass_fds)
        child = Child(name, process, log_path, log_file)
        self.children.append(child)
        return child

    def start(self) -> Child:
        """Start the followers, then the leader; returns the leader."""
        plan = self.plan
        shares = spread_processes(plan.followers + 1, plan.cores)
        security: list[str] = []
        if plan.secure:  # a fresh CA and identities for every run, in the run folder
            identities = plan.out_dir / CERTS_FOLDER
            issue_swarm(identities, swarm=plan.swarm, followers=plan.followers)
            security = ["--secure", str(identities)]
        for follower_id in range(1, plan.followers + 1):
            report = plan.out_dir / f"follower-{follower_id}.json"
            report.unlink(missing_ok=True)
            record = ["--record", str(follower_recording_path(plan.record, follower_id))] if plan.record else []
            self._start(f"follower-{follower_id}", "follower", [
                "--id", str(follower_id), "--report", str(report), *record,
                *self.endpoints.arguments(FOLLOWER), *security,
                *plan.shared_args, *plan.follower_args,
            ], shares[follower_id])
        return self._start("leader", "leader", [
            "--frames", str(plan.frames), "--out", str(plan.out_dir),
            *self.endpoints.arguments(LEADER), *security, "--quiet", *plan.shared_args, *plan.leader_args,
        ], shares[0])

    def _status(self) -> dict:
        return read_status(self.plan.out_dir)

    def watch(self, leader: Child, show_progress: bool) -> int:
        """Follow the mission until the leader exits; its exit code. Raises ChildFailed if a
        follower dies before the leader flies (the leader would wait --wait-s for it). Reads
        each frame record once (`FrameLogTail`), so a long mission costs it no more per look."""
        flying = False
        frame_log = FrameLogTail(self.plan.out_dir / FRAME_LOG)
        degraded = overruns = 0
        with Progress(self.plan.frames, "swarm", enabled=show_progress) as bar:
            while leader.process.poll() is None:
                status = self._status()
                flying = flying or status.get("state") in FLYING_STATES
                if records := frame_log.read_new():
                    last = records[-1]
                    degraded += sum(r["degraded"] for r in records)
                    overruns += sum(1 for r in records if r["overrun_stages"]) if self.plan.realtime else 0
                    bar.update(len(records), alive=f"{len(last['followers_alive'])}/{self.plan.followers}",
                               mIoU=last["miou"], degraded=degraded, **({"overruns": overruns} if overruns else {}))
                elif status.get("state") == "waiting":
                    bar.set(alive=f"{len(status['alive'])}/{status['expected']}")
                dead = [c for c in self.children[:-1] if c.process.poll() is not None]
                if dead and not flying:
                    raise ChildFailed(dead[0])
                if dead:
                    bar.set(lost=",".join(c.name for c in dead))
                time.sleep(POLL_S)
            if records := frame_log.read_new():
                bar.update(len(records))
        return leader.process.returncode

    def stop(self, grace_s: float = STOP_GRACE_S, hurry: threading.Event | None = None) -> None:
        """SIGTERM every child still running, give them `grace_s` seconds (`STOP_GRACE_S` from the
        moment `hurry` is set, if sooner), then SIGKILL the ones that did not stop."""
        for child in self.children:
            if child.process.poll() is None:
                child.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        hurried = False
        while any(child.process.poll() is None for child in self.children) and time.monotonic() < deadline:
            if hurry is not None and hurry.is_set() and not hurried:
                hurried = True
                deadline = min(deadline, time.monotonic() + STOP_GRACE_S)
            time.sleep(0.05)
        for child in self.children:
            if child.process.poll() is None:
                try:
                    os.killpg(child.process.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            child.process.wait()
            child.log_file.close()
        self.lifeline.close()

    def settle_status(self, reason: str, *, override: bool = False) -> None:
        """Once no child runs: `status.json` says `failed` with `reason` unless the leader
        already wrote `done` or `failed` (`override`: the launcher stopped the mission, and its
        reason is the cause; the leader's would only say that it was stopped)."""
        settle_status(self.plan.out_dir, reason, override=override)

    def summary(self) -> dict:
        """The leader's summary.json: it holds every follower's counters, which the leader asked
        them for over Zenoh before it exited."""
        return json.loads((self.plan.out_dir / "summary.json").read_text())


@dataclass
class MissionOutcome:
    """How a swarm mission ended: the exit code (0, 1, or 128 + the signal that stopped it),
    the summary if it completed, else why not."""

    code: int
    summary: dict | None = None
    reason: str | None = None


def run_swarm(plan: SwarmPlan, *, show_progress: bool = True, signals: StopSignals | None = None) -> MissionOutcome:
    """Fly one mission with a local swarm. `signals`: the launcher's stop signals, if the caller
    installed them already (else they are installed for the mission)."""
    if signals is None:
        with StopSignals() as signals:
            return run_swarm(plan, show_progress=show_progress, signals=signals)
    plan.out_dir.mkdir(parents=True, exist_ok=True)
    for stale in (FRAME_LOG, "status.json", "summary.json", "leader.json"):
        (plan.out_dir / stale).unlink(missing_ok=True)
    launcher = SwarmLauncher(plan)
    grace_s, reason, stopped_here = STOP_GRACE_S, "the launcher failed", True
    try:
        try:
            leader = launcher.start()
            code = launcher.watch(leader, show_progress)
            signals.stopping()
            stopped_here = False
            if code == 0:
                grace_s, reason = FINISH_GRACE_S, "the leader exited without saying why"
            else:
                reason = f"the leader {exit_description(code)}" + (f": {error_line(leader)}" if code > 0 else "")
                code = 1
        except Interrupted as interrupt:
            code, reason = 128 + interrupt.signum, f"the swarm was stopped by {interrupt.name}"
        except ChildFailed as failed:
            code, reason = 1, str(failed)
        except Exception as error:
            reason = f"the launcher failed: {type(error).__name__}: {error}"
            raise
        finally:
            signals.stopping()
            launcher.stop(grace_s, signals.hurry)
            trim_frame_log(plan.out_dir / FRAME_LOG)
    finally:
        launcher.settle_status(reason, override=stopped_here)
    if code != 0:
        return MissionOutcome(code, reason=reason)
    if signals.received is not None:  # a signal while the followers finished: no summary
        return MissionOutcome(128 + signals.received, reason=f"the swarm was stopped by "
                                                            f"{signal.Signals(signals.received).name}")
    status = launcher._status()
    if status.get("state") != "done" or not (plan.out_dir / "leader.json").exists():
        return MissionOutcome(1, reason=status.get("reason", "the leader wrote no leader.json"))
    return MissionOutcome(0, summary=launcher.summary())


def _security_line(summary: dict) -> str:
    """How the links were secured, what the nodes refused, and (secure) what Zenoh refused
    before them: messages its access list denied, TLS handshakes it refused (docs/security.md)."""
    secure = summary.get("config", {}).get("secure")
    links = ("links mutual TLS + access list by identity" if secure
             else "links plain TCP, no authentication (--insecure)")
    refused = sum(summary.get("malformed", {}).values()) + sum(
        count for reasons in summary.get("rejected", {}).values() for count in reasons.values())
    line = f"{links}  messages the nodes refused {refused}"
    if "zenoh_refused" in summary:
        zenoh_refused = summary["zenoh_refused"]
        line += (f"  denied by the access list {sum(zenoh_refused['denied'].values())}"
                 f"  TLS handshakes refused {zenoh_refused['handshakes']}")
    return line


def _throughput_line(summary: dict) -> list[str]:
    """Frames per second on both clocks over the mission's span (`records.throughput`), and
    whether the leader segmented the next frame while it finished this one (--pipeline); none for a summary without them."""
    if "throughput" not in summary:
        return []
    rate = summary["throughput"]
    mode = "pipelined (--pipeline)" if summary.get("config", {}).get("pipeline") else "unpipelined"
    return [f"throughput {mode}: device {rate['device_fps']:.2f} fps ({rate['device_span_ms']:,.0f} ms)  "
            f"wall {rate['wall_fps']:.2f} fps ({rate['wall_span_ms']:,.0f} ms), first capture to last fusion"]


def format_summary(summary: dict) -> str:
    """The summary as a Markdown table for the terminal."""
    lines = [
        f"frames {summary['frames']}  complete {summary['frames_complete']}  degraded {summary['frames_degraded']}  "
        f"followers {summary['followers']}  fused {summary['fused_shape'][1]}x{summary['fused_shape'][0]}"
        + (f"  mIoU {summary['miou']:.2f}%" if "miou" in summary else ""),
        *_throughput_line(summary),
        _security_line(summary),
        "",
        "| message | messages | data bytes | payload bytes |",
        "| --- | ---: | ---: | ---: |",
    ]
    for kind, tally in summary["bytes"].items():
        if kind not in ("bnaggregate", "bncall") or tally["messages"]:  # the star topology's only
            lines.append(f"| {kind} | {tally['messages']} | {tally['data_bytes']:,} | {tally['payload_bytes']:,} |")
    per = summary["bytes_per_follower_per_frame"]
    aggregate = f", BN aggregate {per['bnaggregate']:,} B" if per["bnaggregate"] else ""
    lines += ["", f"per follower per frame: result {per['result']:,} B, BN stats {per['bnstats']:,} B{aggregate}", "",
              "| stage | wall p50 ms | wall p95 ms | device p50 ms | device p95 ms |",
              "| --- | ---: | ---: | ---: | ---: |"]
    for stage, stats in summary["latency_ms"].items():
        lines.append(f"| {stage} | {stats['p50']:.1f} | {stats['p95']:.1f} | "
                     f"{stats['device_p50']:.1f} | {stats['device_p95']:.1f} |")
    overruns = summary["overruns"]
    if overruns["frames"] and summary.get("config", {}).get("pace") == "realtime":
        stages = ", ".join(f"{stage} {count}" for stage, count in overruns["per_stage"].items())
        lines += ["", f"the host overran its device time in {overruns['frames']} of {summary['frames']} frames "
                      f"({stages}); the wall clock fell {overruns['wall_behind_device_ms']:.0f} ms behind the device "
                      f"clock. To keep real time: fewer processes per core (--cores), or a slower --board profile."]
    return "\n".join(lines)
