"""UAV cameras over a scene: the leader's wide view, the followers' detailed cells, the fused map.

The leader flies high and sees the whole scene at `leader_hw`; a follower flies low over one cell
of the selection grid and sees it at `follower_hw`; the leader fuses everything into a map of
`fused_hw` over the whole scene. With the defaults (SDD setting) a 2400x1600 scene is seen at
600x400 by the leader (4x coarser), each 1200x800 cell at 600x400 by a follower (2x coarser, twice
the leader's detail), and fused at 1200x800, where a follower's view fills its cell exactly.

Images are resized with `cv2.INTER_AREA` (the mean over each output pixel's footprint, what a
sensor integrates). Label maps are resized by taking the label at each output pixel's centre.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import cv2
import numpy as np

from skyseg_edge.data.geo import Box

#: Low-cost sensor model: optics blur (Gaussian sigma in capture pixels), read noise (DN) and
#: shot-noise gain (DN per DN of signal: variance = read^2 + gain * signal), typical of small
#: CMOS modules.
LOW_COST_BLUR_SIGMA_PX = 0.8
LOW_COST_READ_NOISE_DN = 2.0
LOW_COST_SHOT_GAIN = 0.25


def _check_hw(name: str, hw) -> tuple[int, int]:
    hw = tuple(int(v) for v in hw)
    if len(hw) != 2 or min(hw) < 1:
        raise ValueError(f"{name} must be (height, width) with positive sizes, got {hw}")
    return hw


@dataclass(frozen=True)
class CameraSetup:
    """Capture sizes `(height, width)`, the selection grid `(rows, cols)` and the sensor kind."""

    leader_hw: tuple[int, int] = (400, 600)
    follower_hw: tuple[int, int] = (400, 600)
    fused_hw: tuple[int, int] = (800, 1200)
    grid: tuple[int, int] = (2, 2)
    low_cost: bool = False

    def __post_init__(self) -> None:
        for name in ("leader_hw", "follower_hw", "fused_hw", "grid"):
            object.__setattr__(self, name, _check_hw(name, getattr(self, name)))

    @classmethod
    def floodnet(cls, grid: tuple[int, int] = (2, 2), low_cost: bool = False) -> CameraSetup:
        """The FloodNet setting: 400x300 captures, fused at 800x600."""
        return cls((300, 400), (300, 400), (600, 800), grid, low_cost)


#: The paper's two camera settings by name: SDD (600x400 captures, fused 1200x800) and FloodNet
#: (400x300, fused 800x600).
PAPER_CAMERAS: dict[str, CameraSetup] = {"sdd": CameraSetup(), "floodnet": CameraSetup.floodnet()}


def selection_cells(scene_hw: tuple[int, int], grid: tuple[int, int]) -> list[Box]:
    """The cells of the selection grid in row-major order (cell index = row * cols + col).

    Edges are `floor(i * size / n)`, so the cells tile the scene exactly for any size.
    """
    (h, w), (rows, cols) = _check_hw("scene_hw", scene_hw), _check_hw("grid", grid)
    ys = [i * h // rows for i in range(rows + 1)]
    xs = [j * w // cols for j in range(cols + 1)]
    return [Box(xs[c], ys[r], xs[c + 1], ys[r + 1]) for r in range(rows) for c in range(cols)]


def _area_resize(image: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    return cv2.resize(image, (out_hw[1], out_hw[0]), interpolation=cv2.INTER_AREA)


def resize_labels(labels: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """Label map `(H, W)` -> `out_hw`: the label under each output pixel's centre (255 kept).

    Output pixel i covers input [i * H / h, (i + 1) * H / h); its centre is input row
    floor((i + 0.5) * H / h). Unlike `cv2.INTER_NEAREST` this has no half-pixel shift.
    """
    h, w = _check_hw("out_hw", out_hw)
    in_h, in_w = labels.shape[:2]
    rows = ((np.arange(h) + 0.5) * in_h / h).astype(np.intp)
    cols = ((np.arange(w) + 0.5) * in_w / w).astype(np.intp)
    return labels[rows[:, None], cols[None, :]]


def _crop(array: np.ndarray, box: Box) -> np.ndarray:
    h, w = array.shape[:2]
    if box.width <= 0 or box.height <= 0 or box.x0 < 0 or box.y0 < 0 or box.x1 > w or box.y1 > h:
        raise ValueError(f"{box} is empty or not inside the scene ({w}x{h})")
    return array[box.y0 : box.y1, box.x0 : box.x1]


def _sensor_rng(scene, box: Box | None) -> np.random.Generator:
    """Default noise stream for a low-cost capture: fixed by the scene name and the box."""
    key = f"{scene.name}|{box}".encode()
    return np.random.default_rng(zlib.crc32(key))


def low_cost_sensor(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Optics blur and read + shot noise: uint8 `(H, W, 3)` -> uint8 `(H, W, 3)`."""
    blurred = cv2.GaussianBlur(image, (0, 0), LOW_COST_BLUR_SIGMA_PX).astype(np.float32)
    sigma = np.sqrt(LOW_COST_READ_NOISE_DN**2 + LOW_COST_SHOT_GAIN * blurred)
    noisy = blurred + sigma * rng.standard_normal(blurred.shape, dtype=np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def _capture(scene, region: np.ndarray, out_hw, setup: CameraSetup, rng, box: Box | None) -> np.ndarray:
    image = _area_resize(region, out_hw)
    if setup.low_cost:
        image = low_cost_sensor(image, rng if rng is not None else _sensor_rng(scene, box))
    return image


def leader_capture(scene, setup: CameraSetup, rng: np.random.Generator | None = None) -> np.ndarray:
    """The leader's view of the whole scene: `setup.leader_hw + (3,)` uint8 RGB.

    With `setup.low_cost` the sensor adds blur and noise from `rng`; without one the noise is
    fixed by the scene's name (the same capture every time).
    """
    return _capture(scene, scene.image, setup.leader_hw, setup, rng, None)


def follower_capture(
    scene, box: Box, setup: CameraSetup, rng: np.random.Generator | None = None
) -> np.ndarray:
    """A follower's view of `box` (scene pixels): `setup.follower_hw + (3,)` uint8 RGB."""
    return _capture(scene, _crop(scene.image, box), setup.follower_hw, setup, rng, box)


def leader_labels(scene, setup: CameraSetup) -> np.ndarray:
    """Ground truth at the leader's resolution `setup.leader_hw`."""
    return resize_labels(scene.labels, setup.leader_hw)


def follower_labels(scene, box: Box, setup: CameraSetup) -> np.ndarray:
    """Ground truth of `box` at the follower's resolution `setup.follower_hw`."""
    return resize_labels(_crop(scene.labels, box), setup.follower_hw)


def fused_ground_truth(scene, setup: CameraSetup) -> np.ndarray:
    """Ground truth of the fused map `setup.fused_hw`."""
    return resize_labels(scene.labels, setup.fused_hw)


def box_to_fused(box: Box, scene_hw: tuple[int, int], fused_hw: tuple[int, int]) -> Box:
    """A scene-pixel box in fused-map pixels (edges scaled, halves rounded up).

    Boxes that share an edge in the scene share it in the fused map, so the selection cells tile
    the fused map exactly.
    """
    (sh, sw), (fh, fw) = _check_hw("scene_hw", scene_hw), _check_hw("fused_hw", fused_hw)

    def scale(v: int, fused: int, scene: int) -> int:
        return int(math.floor(v * fused / scene + 0.5))

    return Box(scale(box.x0, fw, sw), scale(box.y0, fh, sh), scale(box.x1, fw, sw), scale(box.y1, fh, sh))
