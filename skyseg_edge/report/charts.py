"""The report's charts as inline SVG, drawn with matplotlib (the optional `[report]` extra).

Each function takes plain lists and returns the `<svg>` element's text, or None when matplotlib
is not installed (the page then shows the tables alone and says how to get the charts).
"""

from __future__ import annotations

import io
from typing import Sequence

#: Colours of the two clocks in every chart.
WALL_COLOUR, DEVICE_COLOUR = "#4c72b0", "#dd8452"
INSTALL_HINT = "pip install 'skyseg-edge[report]'"


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"svg.fonttype": "none", "font.size": 9})
    return plt


def _svg(figure) -> str:
    buffer = io.StringIO()
    figure.savefig(buffer, format="svg", bbox_inches="tight")
    figure.clf()
    text = buffer.getvalue()
    return text[text.index("<svg"):]  # the element only: the XML prolog does not belong in HTML


def available() -> bool:
    """Whether matplotlib can draw the charts."""
    return _pyplot() is not None


def stage_latency(stages: Sequence[str], wall: Sequence[tuple[float, float]],
                  device: Sequence[tuple[float, float]]) -> str | None:
    """Horizontal bars of each stage's p50 on both clocks, the p95 as a whisker; wall and device
    are (p50, p95) per stage, in ms."""
    plt = _pyplot()
    if plt is None:
        return None
    figure, axes = plt.subplots(figsize=(7.5, 0.34 * len(stages) + 1.0))
    rows = range(len(stages))
    for offset, values, colour, label in ((-0.2, wall, WALL_COLOUR, "wall clock (this host)"),
                                          (0.2, device, DEVICE_COLOUR, "device clock (emulated board)")):
        p50 = [v[0] for v in values]
        whisker = [max(0.0, v[1] - v[0]) for v in values]
        axes.barh([r + offset for r in rows], p50, height=0.38, xerr=[[0] * len(p50), whisker], color=colour,
                  label=label, error_kw={"elinewidth": 0.8, "capsize": 2})
    axes.set_yticks(list(rows), stages)
    axes.invert_yaxis()
    axes.set_xlabel("ms (bar: p50, whisker: p95)")
    axes.legend(loc="lower right", frameon=False)
    axes.grid(axis="x", alpha=0.3)
    return _svg(figure)


def frame_latency(frames: Sequence[int], wall_ms: Sequence[float], device_ms: Sequence[float],
                  degraded: Sequence[bool]) -> str | None:
    """End-to-end latency of every frame on both clocks; degraded frames marked."""
    plt = _pyplot()
    if plt is None:
        return None
    figure, axes = plt.subplots(figsize=(7.5, 2.6))
    axes.plot(frames, wall_ms, "o-", color=WALL_COLOUR, label="wall clock", markersize=3)
    axes.plot(frames, device_ms, "s-", color=DEVICE_COLOUR, label="device clock", markersize=3)
    marked = [f for f, d in zip(frames, degraded) if d]
    if marked:
        axes.scatter(marked, [wall_ms[frames.index(f)] for f in marked], s=80, facecolors="none",
                     edgecolors="red", label="degraded", zorder=3)
    axes.set_xlabel("frame")
    axes.set_ylabel("end to end, ms")
    axes.legend(frameon=False)
    axes.grid(alpha=0.3)
    return _svg(figure)


def link_bytes(links: Sequence[str], payload_bytes: Sequence[int]) -> str | None:
    """Horizontal bars of the payload bytes every link carried."""
    plt = _pyplot()
    if plt is None:
        return None
    figure, axes = plt.subplots(figsize=(7.5, 0.3 * len(links) + 0.9))
    axes.barh(range(len(links)), [b / 1e6 for b in payload_bytes], color=WALL_COLOUR)
    axes.set_yticks(range(len(links)), links)
    axes.invert_yaxis()
    axes.set_xlabel("payload MB")
    axes.grid(axis="x", alpha=0.3)
    return _svg(figure)
