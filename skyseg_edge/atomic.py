"""Files that are complete or absent: write beside the target, then rename over it.

A reader (another process, a crashed run's successor) sees either the old file or the whole new
one, never a torn one. The temporary name carries the writer's process id, so processes that
write the same file at once (the scene cache of a swarm) never share one.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside `path` to write to; renamed over `path` when the block ends
    normally, removed when it raises."""
    path = Path(path)
    partial = path.with_name(f"{path.name}.{os.getpid()}.partial")
    try:
        yield partial
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as partial:
        partial.write_text(text, encoding="utf-8")


def write_json_atomic(path: str | os.PathLike, value: object, *, indent: int | None = None) -> None:
    """`value` as JSON (a trailing newline with `indent`)."""
    write_text_atomic(path, json.dumps(value, indent=indent) + ("\n" if indent is not None else ""))
