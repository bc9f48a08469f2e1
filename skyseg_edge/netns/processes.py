"""The service processes: started inside their namespaces, stopped by what the kernel says runs there.

A service starts with `ip netns exec NAMESPACE ...` (which execs the command, so the pid is the
service's own) in a session of its own (a Ctrl-C at the terminal reaches only the runner, which
then stops the services), stdin closed, output appended to its log file.

Stopping asks the kernel which processes are inside the deployment's namespaces
(`ip netns pids`), so it finds every one of them, also those of an `up` that died before it
could record them, and never signals a process outside them.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

#: How long a service gets to close its Zenoh session and write its report after SIGTERM.
STOP_GRACE_S = 10.0
#: How long SIGKILLed processes get to disappear.
KILL_WAIT_S = 5.0
_POLL_S = 0.1


def start_in_namespace(namespace: str, argv: Sequence[str], env: Mapping[str, str],
                       log_path: Path) -> subprocess.Popen:
    """Start `argv` inside `namespace` with exactly `env`, its output appended to `log_path`."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "ab") as log:
        return subprocess.Popen(["ip", "netns", "exec", namespace, *argv], stdin=subprocess.DEVNULL,
                                stdout=log, stderr=subprocess.STDOUT, env=dict(env), start_new_session=True)


def namespace_pids(namespaces: Sequence[str]) -> list[int]:
    """Pids of the processes inside `namespaces` (missing namespaces have none)."""
    pids = []
    for namespace in namespaces:
        listed = subprocess.run(["ip", "netns", "pids", namespace], capture_output=True, text=True, check=False)
        pids += [int(pid) for pid in listed.stdout.split()]
    return pids


def _alive(pid: int) -> bool:
    """Whether `pid` exists and is not a zombie (an exited child not yet reaped)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _signal_all(pids: Sequence[int], signum: int) -> None:
    for pid in pids:
        try:
            os.kill(pid, signum)
        except ProcessLookupError:
            pass


def _wait_gone(pids: Sequence[int], timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while (alive := [pid for pid in pids if _alive(pid)]) and time.monotonic() < deadline:
        time.sleep(_POLL_S)
    return alive


def stop_namespace_processes(namespaces: Sequence[str], grace_s: float = STOP_GRACE_S) -> list[int]:
    """SIGTERM every process inside `namespaces`, wait up to `grace_s`, SIGKILL the rest.
    Returns the pids that had to be killed; RuntimeError if any survives SIGKILL."""
    pids = namespace_pids(namespaces)
    _signal_all(pids, signal.SIGTERM)
    stubborn = _wait_gone(pids, grace_s)
    _signal_all(stubborn, signal.SIGKILL)
    survivors = _wait_gone(stubborn, KILL_WAIT_S)
    if survivors:
        raise RuntimeError(f"processes {survivors} survived SIGKILL")
    return stubborn
