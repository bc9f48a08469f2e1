"""Real-time link shaping: deliver each message when the link model says, in wall time.

`RealTimeShaper.submit` schedules a message on its `LinkModel` and calls the message's `deliver`
callback from the shaper's own thread once the modelled transit has passed on the wall clock,
counted from when the message was sent. The live runtime puts it at the transport's choke point:
on the receiving side `deliver` hands the sample to the node's queue (the subscriber callback
itself never blocks); on the sending side it would do the put. Messages of one link are delivered
in the order they were submitted.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from collections.abc import Callable

from skyseg_edge.emulation.link import LinkModel, Transfer

_log = logging.getLogger(__name__)
_MS_PER_S = 1000.0


class RealTimeShaper:
    """A wall-clock delay queue in front of a `LinkModel`; use as a context manager or `close()`."""

    def __init__(self, links: LinkModel) -> None:
        self.links = links
        self._condition = threading.Condition()
        self._queue: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()
        self._last_due_s: dict[tuple[str, str], float] = {}
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="link-shaper", daemon=True)
        self._thread.start()

    def submit(
        self,
        src: str,
        dst: str,
        nbytes: int,
        send_ms: float,
        deliver: Callable[[], None],
        sent_wall_s: float | None = None,
        not_before_ms: float | None = None,
    ) -> Transfer:
        """Schedule a message sent at device time `send_ms` and deliver it in wall time.

        `sent_wall_s` is when it was sent on the wall clock (`time.time()`, e.g. the header's wall
        stamp when shaping at the receiver); None means now. `not_before_ms` as in
        `LinkModel.schedule`. Returns the modelled `Transfer`.
        """
        with self._condition:
            if self._closing:
                raise RuntimeError("the shaper is closed")
            transfer = self.links.schedule(src, dst, nbytes, send_ms, not_before_ms)
            sent_monotonic_s = time.monotonic() - (0.0 if sent_wall_s is None else time.time() - sent_wall_s)
            link = (src, dst)
            due_s = max(sent_monotonic_s + transfer.transit_ms / _MS_PER_S, self._last_due_s.get(link, 0.0))
            self._last_due_s[link] = due_s
            heapq.heappush(self._queue, (due_s, next(self._order), deliver))
            self._condition.notify_all()
        return transfer

    @property
    def pending(self) -> int:
        """Messages submitted and not yet delivered."""
        with self._condition:
            return len(self._queue)

    def close(self, drain: bool = True) -> int:
        """Stop the shaper; with `drain`, first deliver what is pending at its time.

        Returns the number of messages dropped (0 with `drain`).
        """
        with self._condition:
            if drain:
                self._condition.wait_for(lambda: not self._queue)
            dropped = len(self._queue)
            self._queue.clear()
            self._closing = True
            self._condition.notify_all()
        self._thread.join()
        return dropped

    def __enter__(self) -> RealTimeShaper:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close(drain=exc_info[0] is None)

    def _due_callbacks(self) -> list[Callable[[], None]] | None:
        """Wait for the next due messages and take them; None once closing."""
        with self._condition:
            while True:
                if self._closing:
                    return None
                now_s = time.monotonic()
                if self._queue and self._queue[0][0] <= now_s:
                    due: list[Callable[[], None]] = []
                    while self._queue and self._queue[0][0] <= now_s:
                        due.append(heapq.heappop(self._queue)[2])
                    return due
                timeout_s = self._queue[0][0] - now_s if self._queue else None
                self._condition.wait(timeout_s)

    def _run(self) -> None:
        while (due := self._due_callbacks()) is not None:
            for deliver in due:
                try:
                    deliver()
                except Exception:
                    # One failing delivery must not stop the link for every later message.
                    _log.exception("link shaper: a delivery callback failed")
            with self._condition:
                self._condition.notify_all()
