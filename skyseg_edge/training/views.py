"""Training and validation views: what each UAV's camera sees of a data set's scenes.

`leader` views are the whole scene at the leader's capture size (600x400 in the SDD setting);
`follower` views are the cells of the selection grid at the follower's capture size (600x400 of
one 2x2 cell, twice the leader's detail). Views are rendered once into a cache of .npy files (memory-mapped when
read), in parallel worker processes, so training never waits for the scene generator.
"""

from __future__ import annotations

import multiprocessing
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skyseg_edge.data import (
    CameraSetup,
    follower_capture,
    follower_labels,
    leader_capture,
    leader_labels,
    open_dataset,
    selection_cells,
)
from skyseg_edge.atomic import atomic_path
from skyseg_edge.progress import Progress

VIEW_KINDS = ("leader", "follower")


@dataclass(frozen=True)
class ViewSet:
    """images (N, H, W, 3) uint8 and labels (N, H, W) uint8, possibly memory-mapped."""

    images: np.ndarray
    labels: np.ndarray

    def __len__(self) -> int:
        return len(self.labels)


def _render_scene(job: tuple[str, str, str, int, CameraSetup]) -> tuple[np.ndarray, np.ndarray]:
    spec, split, kind, index, setup = job
    return scene_views(open_dataset(spec, split)[index], kind, setup)


def scene_views(scene, kind: str, setup: CameraSetup) -> tuple[np.ndarray, np.ndarray]:
    """All views of one scene: (views, H, W, 3) images and (views, H, W) labels."""
    if kind == "leader":
        return leader_capture(scene, setup)[None], leader_labels(scene, setup)[None]
    cells = selection_cells(scene.labels.shape[:2], setup.grid)
    images = np.stack([follower_capture(scene, box, setup) for box in cells])
    labels = np.stack([follower_labels(scene, box, setup) for box in cells])
    return images, labels


def build_views(kind: str, split: str, scenes: int, *, dataset: str = "synthetic", setup: CameraSetup = CameraSetup(),
                cache_dir: str | Path, workers: int = 2, show_progress: bool = True) -> ViewSet:
    """The views of the first `scenes` scenes of a split, rendered into `cache_dir` once."""
    if kind not in VIEW_KINDS:
        raise ValueError(f"unknown view kind {kind!r}; valid: {', '.join(VIEW_KINDS)}")
    views_per_scene = 1 if kind == "leader" else setup.grid[0] * setup.grid[1]
    height, width = setup.leader_hw if kind == "leader" else setup.follower_hw
    safe_spec = dataset.replace(":", "_").replace("/", "_")
    stem = Path(cache_dir) / f"{safe_spec}-{split}-{kind}-{width}x{height}-g{setup.grid[0]}x{setup.grid[1]}-n{scenes}"
    images_path, labels_path = stem.with_suffix(".images.npy"), stem.with_suffix(".labels.npy")
    if images_path.exists() and labels_path.exists():
        return ViewSet(np.load(images_path, mmap_mode="r"), np.load(labels_path, mmap_mode="r"))

    stem.parent.mkdir(parents=True, exist_ok=True)
    count = scenes * views_per_scene
    with atomic_path(images_path) as partial_images, atomic_path(labels_path) as partial_labels:
        images = np.lib.format.open_memmap(partial_images, mode="w+", dtype=np.uint8, shape=(count, height, width, 3))
        labels = np.lib.format.open_memmap(partial_labels, mode="w+", dtype=np.uint8, shape=(count, height, width))
        jobs = [(dataset, split, kind, index, setup) for index in range(scenes)]
        context = multiprocessing.get_context("spawn")
        with context.Pool(max(1, workers)) as pool, \
                Progress(scenes, f"rendering {split} {kind} views", enabled=show_progress) as bar:
            for index, (scene_images, scene_labels) in enumerate(pool.imap(_render_scene, jobs)):
                rows = slice(index * views_per_scene, (index + 1) * views_per_scene)
                images[rows], labels[rows] = scene_images, scene_labels
                bar.update(1)
        images.flush()
        labels.flush()
        del images, labels
    return ViewSet(np.load(images_path, mmap_mode="r"), np.load(labels_path, mmap_mode="r"))
