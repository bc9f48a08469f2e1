"""`status.json` in a mission's output folder: where the leader is, and how the mission ended.

The leader writes `waiting`, `flying`, then `done` or `failed` with a `reason`. Whoever started
it settles the file once the leader's process is gone (`settle_status`): the `swarm` launcher,
and `deploy netns` at tear-down, so a leader killed before it could write (SIGKILL, a crash at
start) still leaves `failed` with the reason, never `flying`. In containers nothing outlives the
leader to do it: there the leader's own `failed` (every error, signal and stop) is all there is.
"""

from __future__ import annotations

import json
from pathlib import Path

from skyseg_edge.atomic import write_json_atomic

STATUS_FILE = "status.json"
#: The states a mission ends in.
FINAL_STATES = ("done", "failed")


def read_status(out_dir: Path) -> dict:
    """The folder's status ({} if there is none, or it cannot be read)."""
    try:
        status = json.loads((Path(out_dir) / STATUS_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return status if isinstance(status, dict) else {}


def settle_status(out_dir: Path, reason: str, *, override: bool = False) -> None:
    """Once the leader's process is gone: `failed` with `reason` unless the leader already wrote
    `done` or `failed` (`override`: the caller stopped the mission, and its reason is the cause;
    the leader's would only say that it was stopped)."""
    status = read_status(out_dir)
    if status.get("state") == "done" or (status.get("state") == "failed" and not override):
        return
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    write_json_atomic(Path(out_dir) / STATUS_FILE, {**status, "state": "failed", "reason": reason})
