"""The bench's charts, drawn with matplotlib: line charts (CDFs too) and stacked bars, each saved
as PNG and as SVG beside it (same name, `.svg`).

    line_chart(path, title, x_label, y_label, {"ideal": (xs, ys), ...}, steps=True)
    stacked_bars(path, title, y_label, ["ideal", "wifi"], {"inference": [374, 374], ...})

matplotlib is an optional extra (`pip install -e '.[plots]'`); without it every chart raises
`ChartsUnavailable`, and the harness writes a suite's figures without its charts.
"""

from __future__ import annotations

from pathlib import Path

WIDTH_IN, HEIGHT_IN, DPI = 9.6, 6.0, 100
#: The chart size in pixels of the PNG.
HEIGHT_PX = int(HEIGHT_IN * DPI)


class ChartsUnavailable(RuntimeError):
    """matplotlib is not installed."""


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise ChartsUnavailable("charts need matplotlib: pip install -e '.[plots]'") from None
    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    return plt


def _axes(title: str, x_label: str, y_label: str):
    plt = _pyplot()
    figure, axes = plt.subplots(figsize=(WIDTH_IN, HEIGHT_IN), dpi=DPI)
    axes.set_title(title)
    axes.set_xlabel(x_label)
    axes.set_ylabel(y_label)
    axes.grid(axis="y", color="0.9")
    axes.set_axisbelow(True)
    return figure, axes


def _save(figure, path: Path) -> Path:
    """`path` (PNG) and its SVG sibling; the PNG's path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.tight_layout()
    figure.savefig(path, format="png")
    figure.savefig(path.with_suffix(".svg"), format="svg")
    _pyplot().close(figure)
    return path


def line_chart(path: Path, title: str, x_label: str, y_label: str, series: dict[str, tuple[list, list]],
               *, steps: bool = False, x_ticks: list[float] | None = None) -> Path:
    """One line per series {name: (xs, ys)} with markers, y from 0; `steps` draws a step function (CDFs)."""
    figure, axes = _axes(title, x_label, y_label)
    for name, (x_values, y_values) in series.items():
        if steps:
            axes.step(x_values, y_values, where="post", label=name, linewidth=2)
        else:
            axes.plot(x_values, y_values, marker="o", label=name, linewidth=2)
    if x_ticks and len(x_ticks) >= 2:
        axes.set_xticks(x_ticks)
    axes.set_ylim(bottom=0)
    axes.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return _save(figure, path)


def cdf_chart(path: Path, title: str, x_label: str, samples: dict[str, list[float]]) -> Path:
    """Empirical CDFs of samples {name: values}."""
    series = {}
    for name, values in samples.items():
        ordered = sorted(values)
        series[name] = ([ordered[0], *ordered], [0.0, *((i + 1) / len(ordered) for i in range(len(ordered)))])
    return line_chart(path, title, x_label, "fraction of frames", series, steps=True)


def stacked_bars(path: Path, title: str, y_label: str, categories: list[str], parts: dict[str, list[float]],
                 *, total_format: str = "{:,.0f}") -> Path:
    """One bar per category, stacked from the parts {part: value per category}, bottom first; the
    total above each bar."""
    figure, axes = _axes(title, "", y_label)
    bottoms = [0.0] * len(categories)
    for name, values in parts.items():
        axes.bar(categories, values, width=0.5, bottom=bottoms, label=name)
        bottoms = [bottom + value for bottom, value in zip(bottoms, values)]
    for i, total in enumerate(bottoms):
        axes.annotate(total_format.format(total), (i, total), xytext=(0, 4), textcoords="offset points", ha="center")
    axes.set_ylim(0, max(bottoms) * 1.12 if max(bottoms) > 0 else 1)
    axes.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return _save(figure, path)
