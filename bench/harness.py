"""What every suite shares: options, the results folder, machine info, JSON and Markdown output.

A suite is a module with
- `NAME` and `TITLE`;
- `measure(options: Options) -> dict`: runs the measurement, returns JSON-able figures;
- `markdown(result: dict) -> str`: the tables for stdout and the docs;
- optionally `draw(result: dict, prefix: Path) -> list[Path]`: PNG plots named `<prefix>-*.png`
  (`bench.plots`, each with an SVG beside it; none, with a note, without matplotlib).

`run_suite` wraps one in the common record: `bench/results/SUITE-TIMESTAMP.json` holds the
machine, the git commit, the options, the figures and the names of the plots beside it.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import ModuleType

from bench.plots import ChartsUnavailable
from skyseg_edge.atomic import write_json_atomic
from skyseg_edge.provenance import git_commit

REPO_ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = REPO_ROOT / "bench" / "results"


class BenchError(RuntimeError):
    """A measurement that cannot be made."""


class FigureMismatch(BenchError):
    """A measured figure that is not what it must be; `result` holds every figure measured."""

    def __init__(self, message: str, result: dict):
        super().__init__(message)
        self.result = result


@dataclass(frozen=True)
class Options:
    """The command line of `python -m bench`; None means the suite's own default."""

    quick: bool = False
    out_dir: Path = RESULTS_DIR
    frames: int | None = None
    warmup_frames: int | None = None
    followers: tuple[int, ...] | None = None
    links: tuple[str, ...] | None = None
    leader_weights: str = ""
    follower_weights: str = ""
    threads: int = 2
    stamp: str = field(default_factory=lambda: time.strftime("%Y%m%d-%H%M%S"))

    def pick(self, name: str, full, quick):
        """The option `name` if given, else the suite's default for this mode."""
        value = getattr(self, name)
        if value is not None:
            return value
        return quick if self.quick else full

    @property
    def runs_dir(self) -> Path:
        """Where the swarm runs of this invocation go."""
        return self.out_dir / "runs" / self.stamp

    def to_json(self) -> dict:
        values = asdict(self)
        values["out_dir"] = str(self.out_dir)
        return values


def cpu_model() -> str:
    """The CPU's name from /proc/cpuinfo, else what `platform` knows."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def machine_info() -> dict:
    """CPU, cores, load and the versions of what the figures depend on."""
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "cores_available": len(os.sched_getaffinity(0)),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": _version("torch"),
        "eclipse_zenoh": _version("eclipse-zenoh"),
        "numpy": _version("numpy"),
    }


def machine_line(machine: dict) -> str:
    """One line naming the machine, for the top of a suite's Markdown."""
    return (f"{machine['cpu']}, {machine['cores_available']} cores (load {machine['load_average_1min']} at start), "
            f"Python {machine['python']}, torch {machine['torch']}, eclipse-zenoh {machine['eclipse_zenoh']}")


def markdown_table(header: list[str], rows: list[list], right: set[int] | None = None) -> str:
    """A Markdown table; columns in `right` (default: all but the first) are right-aligned."""
    right = set(range(1, len(header))) if right is None else right
    lines = ["| " + " | ".join(header) + " |",
             "| " + " | ".join("---:" if i in right else "---" for i in range(len(header))) + " |"]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def write_json(path: Path, value: dict) -> None:
    """Write through a temporary name, so a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, value, indent=2)


def run_suite(suite: ModuleType, options: Options) -> tuple[dict, str]:
    """Measure, draw and record one suite; (the record, its Markdown). A figure that is not what
    it must be (FigureMismatch) is recorded with `error` set; other failures raise."""
    started = time.monotonic()
    machine = machine_info()
    record = {
        "suite": suite.NAME,
        "title": suite.TITLE,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": ["python", "-m", "bench", *sys.argv[1:]],
        "machine": machine,
        "git_commit": git_commit(),
        "options": options.to_json(),
    }
    error = None
    try:
        result = suite.measure(options)
    except FigureMismatch as failure:
        result, error = failure.result, str(failure)
    prefix = options.out_dir / f"{suite.NAME}-{options.stamp}"
    try:
        plots = suite.draw(result, prefix) if hasattr(suite, "draw") else []
    except ChartsUnavailable as missing:
        print(f"{suite.NAME}: no charts ({missing})", file=sys.stderr)
        plots = []
    record.update(result=result, plots=[path.name for path in plots],
                  duration_s=round(time.monotonic() - started, 1), error=error)
    write_json(prefix.with_suffix(".json"), record)
    text = "\n".join([f"## {suite.TITLE}", "", machine_line(machine), "", suite.markdown(result)])
    return record, text
