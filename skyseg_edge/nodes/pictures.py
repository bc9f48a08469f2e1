"""A picture per frame: leader image | coarse map | fused map | ground truth, selected cells boxed.

Pictures are written by a background thread, so PNG encoding never sits on a frame's path.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from skyseg_edge.atomic import atomic_path
from skyseg_edge.data import colorize

#: Box colours of followers 1, 2, 3, ... (RGB), repeated beyond.
FOLLOWER_COLOURS = ((255, 60, 60), (60, 200, 255), (255, 220, 40), (200, 80, 255), (80, 255, 120))
PANEL_TITLES = ("leader image", "coarse", "fused", "ground truth")


def follower_colour(follower_id: int) -> tuple[int, int, int]:
    """The RGB colour follower `follower_id`'s cells are drawn in (pictures, recordings, report)."""
    return FOLLOWER_COLOURS[(follower_id - 1) % len(FOLLOWER_COLOURS)]


def _panel(image: np.ndarray, panel_hw: tuple[int, int], nearest: bool) -> np.ndarray:
    interpolation = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
    return cv2.resize(np.ascontiguousarray(image), (panel_hw[1], panel_hw[0]), interpolation=interpolation)


def frame_picture(leader_image: np.ndarray, coarse_labels: np.ndarray, fused_labels: np.ndarray,
                  ground_truth: np.ndarray | None, boxes: Sequence[tuple[int, tuple[int, int, int, int], bool]],
                  title: str = "") -> np.ndarray:
    """The four panels side by side at the leader's capture size, RGB uint8.

    boxes: (follower id, box on the fused grid (x0, y0, x1, y1), arrived) per selected cell;
    a cell whose refinement did not arrive is drawn dashed-looking (thin) and marked "missing".
    """
    panel_hw = leader_image.shape[:2]
    fused_hw = fused_labels.shape
    panels = [
        _panel(leader_image, panel_hw, nearest=False),
        _panel(colorize(coarse_labels), panel_hw, nearest=True),
        _panel(colorize(fused_labels), panel_hw, nearest=True),
        _panel(colorize(ground_truth) if ground_truth is not None else np.zeros_like(leader_image), panel_hw, nearest=True),
    ]
    scale_x, scale_y = panel_hw[1] / fused_hw[1], panel_hw[0] / fused_hw[0]
    for index, panel in enumerate(panels):
        for follower_id, (x0, y0, x1, y1), arrived in boxes:
            colour = follower_colour(follower_id)
            corner0 = (int(x0 * scale_x) + 1, int(y0 * scale_y) + 1)
            corner1 = (int(x1 * scale_x) - 2, int(y1 * scale_y) - 2)
            cv2.rectangle(panel, corner0, corner1, colour, 3 if arrived else 1)
            label = f"F{follower_id}" + ("" if arrived else " missing")
            cv2.putText(panel, label, (corner0[0] + 4, corner0[1] + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, colour, 2)
        cv2.putText(panel, PANEL_TITLES[index], (8, panel_hw[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
    sheet = np.concatenate(panels, axis=1)
    if title:
        banner = np.full((28, sheet.shape[1], 3), 30, np.uint8)
        cv2.putText(banner, title, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1)
        sheet = np.concatenate([banner, sheet], axis=0)
    return sheet


class PictureWriter:
    """Writes RGB pictures as PNG files from a background thread, each complete or absent;
    `close()` waits for all."""

    def __init__(self):
        self._queue: queue.Queue = queue.Queue(maxsize=64)
        self._thread = threading.Thread(target=self._run, name="pictures", daemon=True)
        self._thread.start()

    def submit(self, path: Path, render, *args, **kwargs) -> None:
        """Render `render(*args, **kwargs)` and write it to `path`, off the caller's thread."""
        self._queue.put((path, render, args, kwargs))

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            path, render, args, kwargs = item
            picture = render(*args, **kwargs)
            path.parent.mkdir(parents=True, exist_ok=True)
            encoded, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
            if not encoded:
                raise ValueError(f"cannot encode {path} as PNG")
            with atomic_path(path) as partial:  # a process killed mid-write leaves no torn PNG
                partial.write_bytes(png.tobytes())

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join()
