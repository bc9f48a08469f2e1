"""PNG charts drawn with OpenCV: line charts (CDFs too) and stacked bars, white background.

    line_chart(path, title, x_label, y_label, {"ideal": (xs, ys), ...}, steps=True)
    stacked_bars(path, title, y_label, ["ideal", "wifi"], {"inference": [374, 374], ...})
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

WIDTH_PX, HEIGHT_PX = 960, 600
MARGIN_LEFT_PX, MARGIN_RIGHT_PX, MARGIN_TOP_PX, MARGIN_BOTTOM_PX = 100, 30, 50, 70
FONT = cv2.FONT_HERSHEY_SIMPLEX
#: Tableau 10, as BGR.
COLORS = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148), (75, 86, 140),
          (194, 119, 227), (127, 127, 127), (34, 189, 188), (207, 190, 23)]
INK, GRID = (40, 40, 40), (225, 225, 225)
LEGEND_ROW_PX, LEGEND_SWATCH_PX = 22, 20


def nice_ticks(low: float, high: float, count: int = 6) -> list[float]:
    """Round tick values (1, 2, 5 x 10^n apart) covering [low, high]."""
    if high <= low:
        high = low + 1.0
    raw = (high - low) / count
    magnitude = 10 ** math.floor(math.log10(raw))
    step = next(m * magnitude for m in (1, 2, 5, 10) if m * magnitude >= raw)
    first = math.floor(low / step) * step
    return [first + i * step for i in range(int(math.ceil((high - first) / step)) + 1)]


def _label(value: float) -> str:
    """A tick label: 1.5M, 250k, 1,200, 0.25."""
    if abs(value) >= 1e6:
        return f"{value / 1e6:g}M"
    if abs(value) >= 1e5:
        return f"{value / 1e3:g}k"
    return f"{value:,.0f}" if abs(value) >= 10 or value == int(value) else f"{value:.2g}"


class _Axes:
    """A canvas with axes over the tick ranges, a title, and the legend right of the axes."""

    def __init__(self, title: str, x_label: str, y_label: str, x_ticks: list[float], y_ticks: list[float],
                 legend: list[str], *, label_x_ticks: bool = True):
        legend_px = max(cv2.getTextSize(name, FONT, 0.5, 1)[0][0] for name in legend) + LEGEND_SWATCH_PX + 30
        self.image = np.full((HEIGHT_PX, WIDTH_PX + legend_px, 3), 255, np.uint8)
        self.x_ticks, self.y_ticks = x_ticks, y_ticks
        self.left, self.right = MARGIN_LEFT_PX, WIDTH_PX - MARGIN_RIGHT_PX
        self.top, self.bottom = MARGIN_TOP_PX, HEIGHT_PX - MARGIN_BOTTOM_PX
        for y in y_ticks:
            self.text(_label(y), (self.left - 8, self.py(y)), anchor="right")
            cv2.line(self.image, (self.left, self.py(y)), (self.right, self.py(y)), GRID, 1, cv2.LINE_AA)
        for x in x_ticks if label_x_ticks else ():
            self.text(_label(x), (self.px(x), self.bottom + 20), anchor="center")
        cv2.rectangle(self.image, (self.left, self.top), (self.right, self.bottom), INK, 1, cv2.LINE_AA)
        self.text(title, ((self.left + self.right) // 2, 30), anchor="center", scale=0.65, thickness=2)
        self.text(x_label, ((self.left + self.right) // 2, HEIGHT_PX - 20), anchor="center")
        label = np.full((40, self.bottom - self.top, 3), 255, np.uint8)
        size, _ = cv2.getTextSize(y_label, FONT, 0.5, 1)
        cv2.putText(label, y_label, ((label.shape[1] - size[0]) // 2, 25), FONT, 0.5, INK, 1, cv2.LINE_AA)
        self.image[self.top:self.bottom, 0:40] = cv2.rotate(label, cv2.ROTATE_90_COUNTERCLOCKWISE)
        for i, name in enumerate(legend):
            x, y = self.right + 20, self.top + 10 + LEGEND_ROW_PX * i
            cv2.rectangle(self.image, (x, y - 5), (x + LEGEND_SWATCH_PX, y + 5), COLORS[i % len(COLORS)], -1)
            self.text(name, (x + LEGEND_SWATCH_PX + 8, y))

    def px(self, x: float) -> int:
        x0, x1 = self.x_ticks[0], self.x_ticks[-1]
        return int(round(self.left + (x - x0) / (x1 - x0) * (self.right - self.left)))

    def py(self, y: float) -> int:
        y0, y1 = self.y_ticks[0], self.y_ticks[-1]
        return int(round(self.bottom - (y - y0) / (y1 - y0) * (self.bottom - self.top)))

    def text(self, text: str, at: tuple[int, int], anchor: str = "left", scale: float = 0.5,
             thickness: int = 1, color=INK) -> None:
        (width, height), _ = cv2.getTextSize(text, FONT, scale, thickness)
        x = {"left": at[0], "center": at[0] - width // 2, "right": at[0] - width}[anchor]
        cv2.putText(self.image, text, (x, at[1] + height // 2), FONT, scale, color, thickness, cv2.LINE_AA)

    def save(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), self.image):
            raise OSError(f"could not write {path}")
        return path


def line_chart(path: Path, title: str, x_label: str, y_label: str, series: dict[str, tuple[list, list]],
               *, steps: bool = False, x_ticks: list[float] | None = None) -> Path:
    """One line per series {name: (xs, ys)} with markers, y from 0; `steps` draws a step function (CDFs)."""
    xs = [x for values, _ in series.values() for x in values]
    ys = [y for _, values in series.values() for y in values]
    if not x_ticks or len(x_ticks) < 2:
        x_ticks = nice_ticks(min(xs), max(xs))
    y_ticks = nice_ticks(0.0, max(ys))
    axes = _Axes(title, x_label, y_label, x_ticks, y_ticks, list(series))
    for i, (x_values, y_values) in enumerate(series.values()):
        color = COLORS[i % len(COLORS)]
        points = [(axes.px(x), axes.py(y)) for x, y in zip(x_values, y_values)]
        if steps:
            points = [p for (x, y), (nx, _) in zip(points, points[1:] + points[-1:]) for p in ((x, y), (nx, y))]
        cv2.polylines(axes.image, [np.array(points, np.int32)], False, color, 2, cv2.LINE_AA)
        if not steps:
            for point in points:
                cv2.circle(axes.image, point, 4, color, -1, cv2.LINE_AA)
    return axes.save(path)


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
    totals = [sum(values[i] for values in parts.values()) for i in range(len(categories))]
    axes = _Axes(title, "", y_label, [-0.5, len(categories) - 0.5], nice_ticks(0.0, max(totals) * 1.08),
                 list(parts), label_x_ticks=False)
    bar_px = int(0.5 * (axes.right - axes.left) / len(categories))
    for i, category in enumerate(categories):
        bottom = 0.0
        for j, values in enumerate(parts.values()):
            top = bottom + values[i]
            corners = (axes.px(i) - bar_px // 2, axes.py(top)), (axes.px(i) + bar_px // 2, axes.py(bottom))
            cv2.rectangle(axes.image, *corners, COLORS[j % len(COLORS)], -1)
            bottom = top
        axes.text(total_format.format(totals[i]), (axes.px(i), axes.py(totals[i]) - 12), anchor="center")
        axes.text(category, (axes.px(i), axes.bottom + 20), anchor="center")
    return axes.save(path)
