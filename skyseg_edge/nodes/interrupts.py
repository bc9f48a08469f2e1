"""The launcher's signals: SIGINT, SIGTERM and SIGHUP stop a swarm, whatever the launcher inherited.

A process that a non-interactive shell starts in the background inherits SIGINT ignored, and
Python then installs no KeyboardInterrupt handler; SIGTERM and SIGHUP end a Python process at
once by default, before it can stop its children. `StopSignals` installs explicit handlers for
all three. The first signal raises `Interrupted` in the main thread, wherever it is, so the
launcher leaves what it was doing and stops its children. Once the launcher is stopping
(`stopping()`), a signal no longer raises: it only sets `hurry`, which cuts the children's
grace short. (SIGKILL cannot be handled; the lifeline, `nodes/lifeline.py`, covers it.)
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Sequence

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(KeyboardInterrupt):
    """A stop signal reached the launcher; `signum` says which (exit code 128 + signum)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


class StopSignals:
    """A `with` block in which `STOP_SIGNALS` raise `Interrupted` (the first) or set `hurry`
    (every one after the first, and every one once `stopping()` was called). Main thread only;
    the previous handlers come back on exit."""

    def __init__(self, signals: Sequence[signal.Signals] = STOP_SIGNALS):
        self.signals = tuple(signals)
        #: The first stop signal received, or None.
        self.received: int | None = None
        #: Set by every stop signal: stop the children now.
        self.hurry = threading.Event()
        self._raises = True
        self._previous: dict[int, object] = {}

    def _handle(self, signum: int, _frame: object) -> None:
        if self.received is None:
            self.received = signum
        self.hurry.set()
        if self._raises:
            self._raises = False
            raise Interrupted(signum)

    def stopping(self) -> None:
        """From now on a signal only sets `hurry`: the stop that is under way must not be left."""
        self._raises = False

    def __enter__(self) -> StopSignals:
        self._previous = {sig: signal.signal(sig, self._handle) for sig in self.signals}
        return self

    def __exit__(self, *_exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
