"""The lifeline: no node process outlives the launcher that started it.

The launcher opens a pipe and keeps its write end; every child gets the read end (`pass_fds`)
and its number in the environment variable `SKYSEG_EDGE_LIFELINE_FD`. Nothing is ever written
to the pipe: the kernel closes the write end when the launcher exits, however it exits (a
return, an exception, SIGTERM, SIGKILL), and the read end then sees end-of-file. A watcher
thread in the node waits for that, sets the node's stop event (the node finishes its step,
closes its session and exits as on SIGTERM), and if the process is still there
`LOST_GRACE_S` later, ends it with `os._exit`.

    lifeline = Lifeline()                        # launcher
    Popen(cmd, pass_fds=lifeline.pass_fds, env={**env, **lifeline.environment()})
    ...
    lifeline.close()                             # or just exit

    watch_lifeline(stop)                         # node, first thing in its command

A node started by hand has no lifeline; `watch_lifeline` then does nothing.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable

log = logging.getLogger(__name__)

#: The environment variable that carries the read end's file descriptor number to a child.
LIFELINE_ENV = "SKYSEG_EDGE_LIFELINE_FD"
#: Seconds a node gets to stop by itself once its launcher is gone, before `os._exit`.
LOST_GRACE_S = 2.0
#: The exit code of a node ended by `os._exit` because its launcher is gone.
LOST_EXIT_CODE = 1


class Lifeline:
    """The launcher's side: a pipe whose write end only this process holds."""

    def __init__(self) -> None:
        # os.pipe() descriptors are not inheritable: only the children named in pass_fds get
        # the read end, and no child ever gets the write end.
        self._read_fd, self._write_fd = os.pipe()

    @property
    def pass_fds(self) -> tuple[int]:
        """For `subprocess.Popen(pass_fds=...)`."""
        return (self._read_fd,)

    def environment(self) -> dict[str, str]:
        """For the child's environment: where it finds the read end."""
        return {LIFELINE_ENV: str(self._read_fd)}

    def close(self) -> None:
        """Cut the lifeline now (the children stop); exiting the process does the same."""
        for fd in (self._read_fd, self._write_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        self._read_fd = self._write_fd = -1


def watch_lifeline(stop: threading.Event, *, grace_s: float = LOST_GRACE_S,
                   on_exit: Callable[[], None] | None = None) -> bool:
    """In a node: when the launcher is gone, set `stop`; `grace_s` seconds later, if the process
    is still there, call `on_exit` (last words, e.g. a status file) and `os._exit`.

    Reads (and removes) `SKYSEG_EDGE_LIFELINE_FD` from the environment, so processes this node
    starts do not watch it too; whether there is a lifeline to watch.
    """
    text = os.environ.pop(LIFELINE_ENV, None)
    if text is None:
        return False
    fd = int(text)

    def watch() -> None:
        try:
            while os.read(fd, 1):  # nothing is ever written: this returns b"" at end-of-file
                pass
        except OSError:
            pass
        log.warning("the launcher is gone: stopping")
        stop.set()
        threading.Event().wait(grace_s)
        log.warning("still running %.1f s after the launcher went: exiting", grace_s)
        if on_exit is not None:
            try:
                on_exit()
            except Exception:  # last words must not keep the process alive
                log.exception("while exiting")
        os._exit(LOST_EXIT_CODE)

    threading.Thread(target=watch, name="lifeline", daemon=True).start()
    return True
