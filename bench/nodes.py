"""Node processes for the fault suites (`chaos`, `soak`, `fuzz`): started, watched and stopped here.

The fault suites start the real `python -m skyseg_edge leader` / `follower` processes themselves
(the swarm launcher cannot restart a leader under running followers), on loopback, each in its
own process group, with subprocess only (this process never opens a Zenoh session). What they
share:

- `small_world`: the scenes of a long mission, generated once at a small size into the scene
  cache every node reads (`--scene-cache`): a 500-frame soak needs 500 scenes, which at the
  generator's default 2400x1600 would take 1.4 s and 15 MB each;
- `NodeProcess`: one process with its log, exit code and whether the bench stopped it;
- `rss_kib`, `processes_mentioning`, `crash_lines`: what the suites read back.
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

from bench.harness import REPO_ROOT, BenchError, Options

#: Capture setting of the fault suites: the smaller of the paper's two (400x300, fused 800x600).
CAMERA = "floodnet"
#: Scene size of the fault suites' world (height, width): the leader's 400x300 capture of it is
#: about 1:1, a follower's cell is seen 2x enlarged.
SCENE_HW = (300, 400)
#: How long a node gets to close its session after SIGTERM before its group is killed.
STOP_GRACE_S = 15.0
#: Torch threads of every node process (the swarm launcher's share on a small machine).
NODE_THREADS = 1


def small_world(cache_dir: Path, scenes: int, *, seed: int = 0, scene_hw: tuple[int, int] = SCENE_HW) -> str:
    """Generate the first `scenes` test scenes of `synthetic:SEED:N` at `scene_hw` into
    `cache_dir` (the format `World` caches scenes in, so every node loads them instead of
    generating full-size ones); returns the `--dataset` spec the nodes must fly."""
    from skyseg_edge.world import World

    spec = f"synthetic:{seed}:{scenes}"
    world = World(spec, "test", cache_dir=cache_dir)
    world.dataset.size_hw = tuple(scene_hw)
    world.prepare(range(scenes))
    return spec


def mission_args(options: Options, *, dataset: str, scene_cache: Path, link: str = "ideal", link_seed: int = 0,
                 extra: tuple[str, ...] = ()) -> list[str]:
    """The options every node of a fault-suite mission must agree on."""
    from bench.missions import weights

    leader_weights, follower_weights = weights(options)
    return ["--camera", CAMERA, "--dataset", dataset, "--scene-cache", str(scene_cache),
            "--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights),
            "--link", link, "--link-seed", str(link_seed), "--threads", str(NODE_THREADS), *extra]


def node_command(role: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "skyseg_edge", role, *args]


@dataclass
class NodeProcess:
    """One node process. `expected_exit` is set when the bench signalled it to go."""

    name: str
    command: list[str]
    log_path: Path
    process: subprocess.Popen | None = None
    started_s: float = 0.0
    expected_exit: bool = False
    stopped: bool = False  # SIGSTOPped now
    _log: object = field(default=None, repr=False)

    def start(self) -> NodeProcess:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "w", encoding="utf-8")
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": str(NODE_THREADS),
               "MKL_NUM_THREADS": str(NODE_THREADS)}
        self.process = subprocess.Popen(self.command, cwd=REPO_ROOT, stdout=self._log, stderr=subprocess.STDOUT,
                                        env=env, start_new_session=True)
        self.started_s = time.monotonic()
        return self

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def signal(self, signum: int) -> None:
        if self.alive():
            if signum in (signal.SIGTERM, signal.SIGKILL, signal.SIGINT):
                self.expected_exit = True
            os.kill(self.pid, signum)
            if signum == signal.SIGSTOP:
                self.stopped = True
            elif signum == signal.SIGCONT:
                self.stopped = False

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        """SIGCONT (if stopped), SIGTERM, wait; SIGKILL the group if it does not go. Its exit code."""
        if self.process is None:
            return 0
        if self.alive():
            if self.stopped:
                self.signal(signal.SIGCONT)
            self.signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.kill_group()
        self.process.wait()
        self.close_log()
        return self.process.returncode

    def kill_group(self) -> None:
        self.expected_exit = True
        try:
            os.killpg(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.process.wait()

    def close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    def crashed(self) -> bool:
        """Exited on its own with a non-zero code (not signalled by the bench)."""
        code = self.returncode
        return code is not None and code != 0 and not self.expected_exit


#: Exit codes of a node the bench sent SIGTERM: 0 once its handler is installed, -SIGTERM if it
#: was still loading (killed by the default action), 128 + SIGTERM where the command line
#: reports the signal in its exit code.
STOPPED_EXITS = (0, -signal.SIGTERM, 128 + signal.SIGTERM)


def rss_kib(pid: int) -> int | None:
    """Resident memory of `pid` (VmRSS of /proc/PID/status) in KiB; None if it is gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii", errors="replace") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def processes_mentioning(text: str, *, zombies: bool = False) -> list[tuple[int, str]]:
    """(pid, command line) of live processes whose command line contains `text` (not this one);
    with `zombies`, also the exited ones nobody has reaped yet (the tests count those as left
    behind: their parent never waited for them)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next((line for line in (entry / "status").read_text().splitlines()
                          if line.startswith("State:")), "")
        except OSError:
            continue
        if text in cmdline and (zombies or "zombie" not in state):
            found.append((int(entry.name), cmdline.strip()))
    return found


def kill_left_behind(text: str) -> list[tuple[int, str]]:
    """SIGKILL every process whose command line mentions `text`; the ones found."""
    found = processes_mentioning(text)
    for pid, _ in found:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return found


def crash_lines(log_path: Path) -> list[str]:
    """How a node's log says it failed: the exception line ending each Python traceback
    ('KeyError: ...'), and every one-line `error: ...` the command line ends a failure with."""
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError:
        return []
    found, in_traceback = [], False
    for line in lines:
        if line.startswith("error: "):
            found.append(line.strip()[:300])
        elif line.startswith("Traceback (most recent call last)"):
            in_traceback = True
        elif in_traceback and line and not line.startswith((" ", "\t")) and not line.startswith("During handling"):
            found.append(line.strip()[:300])
            in_traceback = False
    return found


def read_records(path: Path) -> list[dict]:
    """Frame records of a frames.jsonl; a line being written (or cut by a kill) ends the list."""
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except ValueError:
            break
    return records


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def wait_until(condition, timeout_s: float, what: str, *, poll_s: float = 0.2, abort=None) -> None:
    """Wait for `condition()`; BenchError after `timeout_s` or when `abort()` says why."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        reason = abort() if abort is not None else None
        if reason:
            raise BenchError(f"while waiting for {what}: {reason}")
        if time.monotonic() > deadline:
            raise BenchError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(poll_s)


def rejection_counts(report: dict | None) -> dict:
    """A node report's refusals: `malformed` and `dropped` per key kind, and `rejected`
    ({kind: {reason: count}}) where the node counts it."""
    if report is None:
        return {}
    counts = {"malformed": report.get("malformed", {}), "dropped": report.get("dropped", {})}
    if "rejected" in report:
        counts["rejected"] = report["rejected"]
    if "stale_requests" in report:
        counts["stale_requests"] = report["stale_requests"]
    return counts


def lost_on_link(reports: list[dict]) -> dict[str, int]:
    """Messages the emulated link dropped, by type, summed over the reports."""
    total: dict[str, int] = {}
    for report in reports:
        for kind, tally in report.get("lost_on_link", {}).get("by_type", {}).items():
            total[kind] = total.get(kind, 0) + tally["messages"]
    return dict(sorted(total.items()))
