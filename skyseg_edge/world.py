"""The world the swarm flies over: the scenes of a data set, the weather, and the cameras.

Every process builds the same `World` from the same options, so a follower that receives a box
reproduces exactly the capture a real follower would make there, and the evaluator sees exactly
what the swarm sees. Captures are seeded by (seed, scene index, camera position), never by
which follower flies there, so the result does not depend on the assignment of cells.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import re
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skyseg_edge.atomic import atomic_path
from skyseg_edge.config import MissionConfig
from skyseg_edge.data import (
    CLEAN,
    PAPER_CAMERAS,
    WEATHERS,
    Box,
    CameraSetup,
    GeoReference,
    Scene,
    box_to_fused,
    corrupt,
    follower_capture,
    fused_ground_truth,
    leader_capture,
    open_dataset,
    selection_cells,
)

#: Scenes a World keeps in memory: the one being fused and the next one being captured.
RECENT_SCENES = 2
#: Longest data set part of a cached scene's file names.
CACHE_NAME_CHARS = 64
#: Camera ids in capture seeds: the leader, followers (which add the box corner), and the
#: single high-cost UAV of the baselines.
_LEADER_CAMERA = 0
_FOLLOWER_CAMERA = 1
_SINGLE_UAV_CAMERA = 2


@dataclass(frozen=True)
class Weather:
    """A test-time shift: `clean` or one of the corruptions at severity 1-5.

    onset_scene: scenes before this index are seen clear, the corruption from it on (a stream
    that flies into weather at a stated frame; 0: from the first scene).
    gradient: the corruption's strength varies across the scene, from none at its west edge to
    full at its east edge, so followers over different cells see different shifts; each pixel
    of a capture blends the clear and the corrupted capture by its ground position's weight.
    """

    corruption: str = CLEAN
    severity: int = 5
    onset_scene: int = 0
    gradient: bool = False

    def __post_init__(self) -> None:
        if self.corruption not in WEATHERS:
            raise ValueError(f"unknown weather {self.corruption!r}; valid: {', '.join(WEATHERS)}")
        if not 1 <= self.severity <= 5:
            raise ValueError(f"severity must be 1..5, got {self.severity}")
        if self.onset_scene < 0:
            raise ValueError(f"the weather's onset scene must be 0 or more, got {self.onset_scene}")

    def corrupts(self, scene_index: int) -> bool:
        return self.corruption != CLEAN and scene_index >= self.onset_scene

    def apply(self, image: np.ndarray, rng: np.random.Generator, *, scene_index: int = 0,
              x_range: tuple[float, float] = (0.0, 1.0)) -> np.ndarray:
        """`image` (H, W, 3) uint8 under this weather. x_range: the west and east edges of the
        capture as fractions of the scene's width (where the gradient's weight is read)."""
        if not self.corrupts(scene_index):
            return image
        corrupted = corrupt(image, self.corruption, self.severity, rng)
        if not self.gradient:
            return corrupted
        width = image.shape[1]
        west, east = x_range
        weight = (west + (east - west) * (np.arange(width) + 0.5) / width).astype(np.float32)[None, :, None]
        blended = image.astype(np.float32) + weight * (corrupted.astype(np.float32) - image.astype(np.float32))
        return np.clip(np.rint(blended), 0, 255).astype(np.uint8)


class World:
    """Scenes of one data set split seen through the swarm's cameras under one weather.

    dataset: an `open_dataset` spec (`synthetic[:SEED]`, `sdd:PATH`, `floodnet:PATH`).
    setup: the camera setup; None takes the data set's own.
    cache_dir: where generated scenes are kept as .npy files, so that several processes (and
    repeated frames) do not generate the same scene again.
    """

    def __init__(self, dataset: str = "synthetic", split: str = "test", *, setup: CameraSetup | None = None,
                 weather: Weather = Weather(), seed: int = 0, cache_dir: str | Path | None = None):
        self.spec = dataset
        self.split = split
        self.dataset = open_dataset(dataset, split)
        self.setup = setup or self.dataset.camera
        self.weather = weather
        self.seed = seed
        self.cache_dir = Path(cache_dir) if cache_dir else None
        #: The scenes used last, newest last: a pipelined leader (`--pipeline`) captures the
        #: next scene on another thread while it fuses this one.
        self._recent: collections.OrderedDict[int, Scene] = collections.OrderedDict()
        self._recent_lock = threading.Lock()

    def __len__(self) -> int:
        return len(self.dataset)

    @property
    def class_names(self) -> tuple[str, ...]:
        return tuple(self.dataset.class_names)

    def scene(self, index: int) -> Scene:
        """Scene `index` of the split (the last `RECENT_SCENES` are kept in memory); safe to call
        from several threads."""
        with self._recent_lock:
            if index in self._recent:
                self._recent.move_to_end(index)
                return self._recent[index]
        scene = self._cached(index) if self.cache_dir else self.dataset[index]
        with self._recent_lock:
            self._recent[index] = scene
            while len(self._recent) > RECENT_SCENES:
                self._recent.popitem(last=False)
        return scene

    def _cached(self, index: int) -> Scene:
        stem = self.cache_dir / f"{_cache_name(self.dataset.name)}-{self.split}-{index:06d}"
        paths = {part: stem.with_suffix(f".{part}") for part in ("image.npy", "labels.npy", "meta.json")}
        if all(path.exists() for path in paths.values()):
            meta = json.loads(paths["meta.json"].read_text())
            return Scene(
                image=np.load(paths["image.npy"], mmap_mode="r"),
                labels=np.load(paths["labels.npy"], mmap_mode="r"),
                class_names=tuple(meta["class_names"]),
                geo=GeoReference(**meta["geo"]),
                name=meta["name"],
            )
        scene = self.dataset[index]
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        meta = {"class_names": list(scene.class_names), "geo": dataclasses.asdict(scene.geo), "name": scene.name}
        for part, write in (
            ("image.npy", lambda f: np.save(f, scene.image)),
            ("labels.npy", lambda f: np.save(f, scene.labels)),
            ("meta.json", lambda f: f.write(json.dumps(meta).encode())),
        ):
            with atomic_path(paths[part]) as partial, open(partial, "wb") as f:
                write(f)
        return scene

    def prepare(self, indices) -> None:
        """Generate and cache these scenes ahead of a mission (needs a cache_dir)."""
        for index in indices:
            self._cached(index)

    def scene_hw(self, index: int) -> tuple[int, int]:
        return tuple(self.scene(index).labels.shape[:2])

    def cells(self, index: int) -> list[Box]:
        """The selection grid's cells in scene pixels, row-major."""
        return selection_cells(self.scene_hw(index), self.setup.grid)

    def box_over_the_wire(self, index: int, box: Box) -> Box:
        """The box a follower flies to: sent as GPS corners and turned back into scene pixels."""
        geo = self.scene(index).geo
        return Box.from_gps(box.to_gps(geo), geo)

    def fused_boxes(self, index: int) -> list[Box]:
        """The same cells in fused-map pixels."""
        scene_hw = self.scene_hw(index)
        return [box_to_fused(box, scene_hw, self.setup.fused_hw) for box in self.cells(index)]

    def leader_image(self, index: int) -> np.ndarray:
        """The leader's wide low-definition capture, (leader_h, leader_w, 3) uint8."""
        rng = np.random.default_rng([self.seed, index, _LEADER_CAMERA])
        image = leader_capture(self.scene(index), self.setup, rng=rng)
        return self.weather.apply(image, rng, scene_index=index)

    def follower_image(self, index: int, box: Box) -> np.ndarray:
        """A follower's high-definition capture of `box`, (follower_h, follower_w, 3) uint8."""
        rng = np.random.default_rng([self.seed, index, _FOLLOWER_CAMERA, box.x0, box.y0])
        image = follower_capture(self.scene(index), box, self.setup, rng=rng)
        width = self.scene_hw(index)[1]
        return self.weather.apply(image, rng, scene_index=index, x_range=(box.x0 / width, box.x1 / width))

    def single_uav_image(self, index: int) -> np.ndarray:
        """The baselines' capture: one high-cost UAV sees the whole scene at the fused size,
        (fused_h, fused_w, 3) uint8, with the same ground detail as a follower's cell."""
        rng = np.random.default_rng([self.seed, index, _SINGLE_UAV_CAMERA])
        setup = dataclasses.replace(self.setup, leader_hw=self.setup.fused_hw)
        image = leader_capture(self.scene(index), setup, rng=rng)
        return self.weather.apply(image, rng, scene_index=index)

    def ground_truth(self, index: int) -> np.ndarray:
        """Labels on the fused grid, (fused_h, fused_w)."""
        return fused_ground_truth(self.scene(index), self.setup)


def _cache_name(dataset_name: str) -> str:
    """A file-name part for a data set (`synthetic:0`, `sdd:/data/sdd`, ...): scenes are cached by
    data set, split and index, so one cache folder may serve several data sets. Long names keep a
    prefix and a hash of the whole."""
    name = re.sub(r"[^A-Za-z0-9]+", "_", dataset_name).strip("_")
    if len(name) <= CACHE_NAME_CHARS:
        return name
    return f"{name[:CACHE_NAME_CHARS - 9]}-{hashlib.sha256(dataset_name.encode()).hexdigest()[:8]}"


def mission_world(config: MissionConfig, *, onset_scene: int = 0, gradient: bool = False) -> World:
    """The world of a mission: its data set and split, cameras (size, grid, sensor) and weather
    (its corruption from `onset_scene` on, across the scene if `gradient`: see `Weather`)."""
    dataset = open_dataset(config.dataset, config.split)
    base = PAPER_CAMERAS.get(config.camera, dataset.camera)
    setup = dataclasses.replace(base, grid=tuple(config.grid), low_cost=config.low_cost)
    weather = Weather(config.corruption, config.severity, onset_scene=onset_scene, gradient=gradient)
    return World(config.dataset, config.split, setup=setup, weather=weather, seed=config.seed,
                 cache_dir=config.scene_cache or None)
