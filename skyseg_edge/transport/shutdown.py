"""Graceful shutdown on SIGINT and SIGTERM.

A node runs its loop inside `stop_on_signals()` and its Transport's `with` block, and polls the
event between steps (queue waits with a timeout):

    with stop_on_signals() as stop, Transport(...) as transport:
        while not stop.is_set():
            ...

The first signal only sets the event, so the loop finishes its step and the `with` blocks close
the session (a session left open keeps the process alive for about 20 s). A second signal raises
KeyboardInterrupt to leave a step that does not end; the `with` blocks still close the session.
Signal handlers can only be installed from the main thread.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Iterator, Sequence

log = logging.getLogger(__name__)

SHUTDOWN_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def stop_on_signals(signals: Sequence[signal.Signals] = SHUTDOWN_SIGNALS, *,
                    stop: threading.Event | None = None) -> Iterator[threading.Event]:
    """An event set by the first of `signals` (`stop`, or a new one); the previous handlers come
    back on exit. The handlers are installed explicitly, so a signal the process inherited as
    ignored (SIGINT in a background job of a non-interactive shell) stops it all the same."""
    stop = stop if stop is not None else threading.Event()
    received: list[int] = []

    def handle(signum: int, _frame: object) -> None:
        if received:
            raise KeyboardInterrupt
        received.append(signum)
        log.info("%s received: shutting down", signal.Signals(signum).name)
        # Event.set takes a lock that the interrupted main thread may hold (inside
        # Event.wait); setting it from another thread cannot deadlock.
        threading.Thread(target=stop.set, name="shutdown").start()

    previous = {sig: signal.signal(sig, handle) for sig in signals}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
