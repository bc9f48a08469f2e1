"""A dependency-free progress bar for long work (training, evaluation, missions).

Writes one updating line to a terminal; when the stream is not a terminal (logs, CI) it writes a
plain line every `log_every_s` seconds instead, so logs stay readable.
"""

from __future__ import annotations

import sys
import time
from typing import IO


def _format_duration(seconds: float) -> str:
    seconds = max(0, int(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"


class Progress:
    """`with Progress(total, "training") as bar: bar.update(1, loss=0.3)`."""

    def __init__(self, total: int, description: str = "", *, stream: IO[str] | None = None,
                 width: int = 28, log_every_s: float = 10.0, enabled: bool = True, initial: int = 0):
        self.total = max(total, 0)
        self.description = description
        self.stream = stream or sys.stderr
        self.width = width
        self.log_every_s = log_every_s
        self.enabled = enabled
        self.count = initial
        self._initial = initial
        self._start = time.monotonic()
        self._last_log = 0.0
        self._fields: dict[str, object] = {}
        self._interactive = bool(getattr(self.stream, "isatty", lambda: False)())

    def __enter__(self) -> "Progress":
        self._render(force=True)
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, steps: int = 1, **fields: object) -> None:
        self.count += steps
        self._fields.update(fields)
        self._render()

    def set(self, **fields: object) -> None:
        self._fields.update(fields)
        self._render()

    def line(self) -> str:
        elapsed = time.monotonic() - self._start
        done = self.count - self._initial
        rate = done / elapsed if elapsed > 0 else 0.0
        fraction = self.count / self.total if self.total else 1.0
        filled = int(round(self.width * min(fraction, 1.0)))
        bar = "#" * filled + "-" * (self.width - filled)
        eta = (self.total - self.count) / rate if rate > 0 else float("nan")
        fields = " ".join(f"{k}={_format_value(v)}" for k, v in self._fields.items())
        eta_text = _format_duration(eta) if eta == eta else "--:--"
        return (f"{self.description} [{bar}] {self.count}/{self.total} "
                f"{_format_duration(elapsed)}<{eta_text} {rate:.2f}/s {fields}").rstrip()

    def _render(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if self._interactive:
            self.stream.write("\r\x1b[2K" + self.line())
            self.stream.flush()
        elif force or now - self._last_log >= self.log_every_s or self.count >= self.total:
            self._last_log = now
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._interactive:
            self.stream.write("\r\x1b[2K" + self.line() + "\n")
            self.stream.flush()
        self.enabled = False


def _format_value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
