"""The evaluation's figure: grouped bar charts drawn with OpenCV (no plotting library).

One PNG, two panels stacked: the overall table as bars per weather column (one bar per
method), and adaptation off vs on per weather column.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

#: Panel size (width, height) in pixels and the plot area's margins.
PANEL_WH = (1200, 440)
MARGIN_LEFT, MARGIN_RIGHT, MARGIN_TOP, MARGIN_BOTTOM = 70, 20, 80, 45
#: Share of a group's width taken by its bars.
GROUP_FILL = 0.8
Y_TICKS = 5
FONT = cv2.FONT_HERSHEY_SIMPLEX
#: Series colours (BGR): blue, orange, green, red, purple, brown (the common categorical palette).
SERIES_BGR = ((180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148), (75, 86, 140))
WHITE, BLACK, GRID = (255, 255, 255), (0, 0, 0), (220, 220, 220)


def _axis_max(values: list[float]) -> float:
    """The y-axis top: the largest value rounded up to a multiple of 10 (at least 10, at most 100)."""
    finite = [v for v in values if not math.isnan(v)]
    top = max(finite, default=0.0)
    return float(min(100, max(10, 10 * math.ceil(top / 10.0))))


def bar_panel(title: str, groups: list[str], series: list[tuple[str, list[float]]],
              size_wh: tuple[int, int] = PANEL_WH, y_label: str = "mIoU (%)") -> np.ndarray:
    """A grouped bar chart, (H, W, 3) uint8 BGR. series: (label, one value per group); NaN: no bar."""
    width, height = size_wh
    image = np.full((height, width, 3), 255, np.uint8)
    x0, x1, y0, y1 = MARGIN_LEFT, width - MARGIN_RIGHT, MARGIN_TOP, height - MARGIN_BOTTOM
    top = _axis_max([v for _, values in series for v in values])

    def y_of(value: float) -> int:
        return int(round(y1 - (y1 - y0) * value / top))

    cv2.putText(image, title, (x0, 26), FONT, 0.6, BLACK, 1, cv2.LINE_AA)
    legend_x = x0
    for k, (label, _) in enumerate(series):
        color = SERIES_BGR[k % len(SERIES_BGR)]
        cv2.rectangle(image, (legend_x, 42), (legend_x + 14, 56), color, -1)
        cv2.putText(image, label, (legend_x + 20, 55), FONT, 0.45, BLACK, 1, cv2.LINE_AA)
        legend_x += 20 + cv2.getTextSize(label, FONT, 0.45, 1)[0][0] + 24
    for tick in range(Y_TICKS + 1):
        value = top * tick / Y_TICKS
        y = y_of(value)
        cv2.line(image, (x0, y), (x1, y), GRID, 1)
        cv2.putText(image, f"{value:g}", (x0 - 40, y + 4), FONT, 0.4, BLACK, 1, cv2.LINE_AA)
    cv2.putText(image, y_label, (8, y0 - 12), FONT, 0.4, BLACK, 1, cv2.LINE_AA)
    group_w = (x1 - x0) / max(len(groups), 1)
    bar_w = group_w * GROUP_FILL / max(len(series), 1)
    for g, group in enumerate(groups):
        left = x0 + g * group_w + group_w * (1 - GROUP_FILL) / 2
        for k, (_, values) in enumerate(series):
            value = values[g]
            if math.isnan(value):
                continue
            bx0, bx1 = int(round(left + k * bar_w)), int(round(left + (k + 1) * bar_w)) - 2
            cv2.rectangle(image, (bx0, y_of(value)), (bx1, y1), SERIES_BGR[k % len(SERIES_BGR)], -1)
            text = f"{value:.1f}"
            text_w = cv2.getTextSize(text, FONT, 0.35, 1)[0][0]
            cv2.putText(image, text, ((bx0 + bx1 - text_w) // 2, y_of(value) - 4), FONT, 0.35, BLACK, 1, cv2.LINE_AA)
        label_w = cv2.getTextSize(group, FONT, 0.5, 1)[0][0]
        cv2.putText(image, group, (int(x0 + (g + 0.5) * group_w - label_w / 2), y1 + 25), FONT, 0.5, BLACK, 1,
                    cv2.LINE_AA)
    cv2.line(image, (x0, y1), (x1, y1), BLACK, 1)
    cv2.line(image, (x0, y0), (x0, y1), BLACK, 1)
    return image


def table_panel(title: str, rows: list[dict], columns: list[str], headers: dict[str, str]) -> np.ndarray:
    """One table's rows as a grouped bar chart over `columns`."""
    series = [(row["method"], [float(row[c]) for c in columns]) for row in rows]
    return bar_panel(title, [headers.get(c, c) for c in columns], series)


def write_figure(path: str | Path, panels: list[np.ndarray]) -> Path:
    """Stack the panels vertically into one PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.concatenate(panels, axis=0)):
        raise OSError(f"could not write {path}")
    return path
