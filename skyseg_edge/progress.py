"""A progress bar for long work (training, evaluation, missions), drawn by tqdm.

On a terminal: one updating line. When the stream is not a terminal (logs, CI): a plain line
every `log_every_s` seconds instead (tqdm's carriage-return refreshes become whole lines), so
logs stay readable.
"""

from __future__ import annotations

import sys
from typing import IO

from tqdm import tqdm


class _WholeLines:
    """A stream for tqdm that writes each refresh of the bar as a line of its own."""

    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream

    def write(self, text: str) -> None:
        line = text.replace("\r", "").rstrip()
        if line:
            self.stream.write(line + "\n")

    def flush(self) -> None:
        self.stream.flush()


class Progress:
    """`with Progress(total, "training") as bar: bar.update(1, loss=0.3)`; `bar.set(...)` changes
    the fields shown after the bar without a step; `bar.count` is the steps done."""

    def __init__(self, total: int, description: str = "", *, stream: IO[str] | None = None,
                 log_every_s: float = 10.0, enabled: bool = True, initial: int = 0):
        stream = stream or sys.stderr
        interactive = bool(getattr(stream, "isatty", lambda: False)())
        self.count = initial
        self._fields: dict[str, str] = {}
        self._bar = tqdm(total=max(total, 0), desc=description, initial=initial, disable=not enabled,
                         file=stream if interactive else _WholeLines(stream), dynamic_ncols=interactive,
                         ascii=not interactive, mininterval=0.1 if interactive else log_every_s,
                         bar_format="{desc} {bar:28} {n_fmt}/{total_fmt} {elapsed}<{remaining} {rate_fmt}{postfix}")

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, steps: int = 1, **fields: object) -> None:
        self.count += steps
        self._show(fields, refresh=False)
        self._bar.update(steps)

    def set(self, **fields: object) -> None:
        self._show(fields, refresh=True)

    def _show(self, fields: dict[str, object], *, refresh: bool) -> None:
        if fields:
            self._fields.update({key: _format_value(value) for key, value in fields.items()})
            self._bar.set_postfix_str(" ".join(f"{k}={v}" for k, v in self._fields.items()), refresh=refresh)

    def close(self) -> None:
        self._bar.close()


def _format_value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
