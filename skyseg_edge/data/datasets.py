"""Data sets of scenes: the synthetic generator's splits and the real SDD and FloodNet folders.

`open_dataset(spec, split)` with `spec`:
- `synthetic`, `synthetic:SEED` or `synthetic:SEED:N`: generated scenes of family SEED (default
  0); each split uses its own range of scene indices (`SYNTHETIC_SPLITS`), N scenes (default:
  train 2000, val 100, test 100);
- `districts`, `districts:SEED`, `districts:SEED:N`: the same, in the world of districts
  (`data.districts`: built quarters beside fields, forest and water);
- `sdd:PATH`: the Semantic Drone Dataset in either layout: Kaggle's (`original_images/*.jpg`,
  `label_images_semantic/*.png` of class indices; `SDD_CLASSES`) or the original release's
  (`training_set/images/*.jpg`, RGB label maps `training_set/gt/semantic/label_images/*.png`, the
  class table `class_dict.csv` of name, r, g, b rows); 23 classes; 6000x4000, seen by the leader
  at 600x400;
- `floodnet:PATH`: FloodNet-Supervised (`<split>/<split>-org-img/*.jpg`,
  `<split>/<split>-label-img/*_lab.png`; 10 classes; 4000x3000, seen at 400x300).

A data set is a lazy sequence of `Scene`: files are decoded (scenes generated) only when asked
for. Real data sets check every file's header when they are opened; a file that cannot be read, a
label map of another size than its image, or a label map that is not single-channel class indices
is listed in `skipped` with its path and the reason, and left out. Iterating skips (and lists) a
file that fails only when decoded; indexing it raises `DatasetError`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import csv

import cv2
import numpy as np

from skyseg_edge.data.cameras import CameraSetup
from skyseg_edge.data.classes import FLOODNET_CLASSES, IGNORE_INDEX, SDD_CLASSES
from skyseg_edge.data.files import read_image_header
from skyseg_edge.data.geo import GeoReference
from skyseg_edge.data.scenes import DEFAULT_SCENE_HW, Scene, generate_scene

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class SyntheticSplit:
    """Scene indices `first_index .. first_index + INDICES_PER_SPLIT - 1`, `default_length` used."""

    first_index: int
    default_length: int


#: Disjoint index ranges of the synthetic splits (the same for every seed).
INDICES_PER_SPLIT = 1_000_000
SYNTHETIC_SPLITS = {
    "train": SyntheticSplit(0, 2000),
    "val": SyntheticSplit(1_000_000, 100),
    "test": SyntheticSplit(2_000_000, 100),
}
DEFAULT_SYNTHETIC_SEED = 0
#: The spec that names each generated world (`scenes.WORLDS`): `synthetic` the suburban one the
#: shipped checkpoints were trained on, `districts` scenes made of districts (`data.districts`).
SYNTHETIC_SPEC_OF_WORLD = {"suburban": "synthetic", "districts": "districts"}

#: The real data sets carry no geo-reference; scenes get a nominal one. SDD: Graz, Austria, about
#: 1 cm/px (6000x4000 images from 5-30 m). FloodNet: Houston, Texas, 1.5 cm/px (its paper).
SDD_NOMINAL_GEO = GeoReference(47.07, 15.44, 0.01)
FLOODNET_NOMINAL_GEO = GeoReference(29.76, -95.37, 0.015)
#: Share of the (sorted) SDD images in val and test; SDD has no official split. Consecutive
#: images overlap, so the split is by blocks (train first, then val, then test), not shuffled;
#: it depends on the image file names only, not on which files turn out to be unusable.
SDD_HOLDOUT_SHARE = 0.1
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


class DatasetError(ValueError):
    """A data set that cannot be opened (wrong folder, bad spec) or a scene that cannot be read."""


class _Unreadable(Exception):
    """A file that fails when decoded."""

    def __init__(self, path: Path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.entry = (str(path), reason)


class Dataset(Sequence):
    """A lazy, indexable sequence of `Scene`, with what a consumer needs to know about it."""

    name: str
    class_names: tuple[str, ...]
    camera: CameraSetup
    skipped: list[tuple[str, str]]

    def _load(self, i: int) -> Scene:
        raise NotImplementedError

    def _index(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"scene {i} out of range for {self.name} ({n} scenes)")
        return i % n

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        return self._load(self._index(int(i)))

    def __iter__(self) -> Iterator[Scene]:
        for i in range(len(self)):
            yield self[i]

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name}: {len(self)} scenes, {len(self.class_names)} classes>"


class SyntheticDataset(Dataset):
    """Generated scenes `generate_scene(seed, first_index + i, world=world)`."""

    def __init__(self, seed: int, split: str, length: int | None = None, size_hw=DEFAULT_SCENE_HW, *,
                 world: str = "suburban"):
        spec = SYNTHETIC_SPLITS[split]
        length = spec.default_length if length is None else length
        if not 0 <= length <= INDICES_PER_SPLIT:
            raise DatasetError(f"synthetic split length must be in 0..{INDICES_PER_SPLIT}, got {length}")
        self.seed, self.split, self.first_index, self.length = seed, split, spec.first_index, length
        self.size_hw = size_hw
        self.world = world
        self.name = f"{SYNTHETIC_SPEC_OF_WORLD[world]}:{seed}"
        self.class_names = FLOODNET_CLASSES
        self.camera = CameraSetup()
        self.skipped = []

    def __len__(self) -> int:
        return self.length

    def scene_index(self, i: int) -> int:
        """The generator index of the i-th scene of this split."""
        return self.first_index + self._index(i)

    def _load(self, i: int) -> Scene:
        return generate_scene(self.seed, self.first_index + i, self.size_hw, world=self.world)


@dataclass(frozen=True)
class _Pair:
    image: Path
    labels: Path


class FolderDataset(Dataset):
    """Image and label-map files on disk, checked at open time, decoded when asked for.

    Label maps hold class indices, or, with `colors`, RGB colours: `colors` is a `ColorTable`
    that turns each colour into its class index (or IGNORE_INDEX). Index values in `ignored`
    (a data set's label for "no agreed class") become IGNORE_INDEX.
    """

    def __init__(
        self, name: str, pairs: list[_Pair], class_names, camera: CameraSetup, geo: GeoReference, skipped,
        colors: ColorTable | None = None, ignored: tuple[int, ...] = (),
    ):
        self.name, self.class_names, self.camera, self.geo = name, tuple(class_names), camera, geo
        self.colors, self.ignored = colors, ignored
        self.skipped = list(skipped)
        self.pairs = []
        for pair in pairs:
            problem = _pair_problem(pair, colors)
            if problem:
                self.skipped.append((str(problem[0]), problem[1]))
            else:
                self.pairs.append(pair)

    def __len__(self) -> int:
        return len(self.pairs)

    def _load(self, i: int) -> Scene:
        pair = self.pairs[i]
        try:
            image, labels = _read_pair(pair, len(self.class_names), self.colors, self.ignored)
        except _Unreadable as error:
            if error.entry not in self.skipped:
                self.skipped.append(error.entry)
            raise DatasetError(str(error)) from None
        return Scene(image, labels, self.class_names, self.geo, pair.image.stem)

    def __iter__(self) -> Iterator[Scene]:
        for i in range(len(self)):
            try:
                yield self._load(i)
            except DatasetError:
                continue


@dataclass(frozen=True)
class ColorTable:
    """RGB label colours -> class indices: `keys` (K,) int64, r << 16 | g << 8 | b, sorted, and
    `indices` (K,) uint8, the class index (or IGNORE_INDEX) of each; `source` names the file."""

    keys: np.ndarray
    indices: np.ndarray
    source: str

    def decode(self, rgb: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
        """(H, W, 3) uint8 RGB -> (H, W) uint8 class indices, and up to 5 colours not in the table."""
        key = (rgb[..., 0].astype(np.int64) << 16) | (rgb[..., 1].astype(np.int64) << 8) | rgb[..., 2]
        position = np.clip(np.searchsorted(self.keys, key), 0, len(self.keys) - 1)
        known = self.keys[position] == key
        if not known.all():
            unknown = np.unique(key[~known])[:5]
            return np.empty(0, np.uint8), [(int(k >> 16), int(k >> 8 & 255), int(k & 255)) for k in unknown]
        return self.indices[position], []


def _pair_problem(pair: _Pair, colors: ColorTable | None = None) -> tuple[Path, str] | None:
    """(path, reason) if a pair's headers show it cannot be used, else None."""
    try:
        image = read_image_header(pair.image)
    except (OSError, ValueError) as error:
        return pair.image, f"unreadable image: {error}"
    try:
        labels = read_image_header(pair.labels)
    except (OSError, ValueError) as error:
        return pair.labels, f"unreadable label map: {error}"
    if colors is not None and labels.channels != 3:
        return pair.labels, f"label map has {labels.channels} channels; expected RGB colours of {colors.source}"
    if colors is None and (labels.palette or labels.channels != 1):
        kind = "a palette image" if labels.palette else f"{labels.channels} channels"
        return pair.labels, f"label map has {kind}; expected single-channel class indices"
    if labels.hw != image.hw:
        return (
            pair.labels,
            f"label map is {labels.width}x{labels.height} but its image {pair.image.name} is {image.width}x{image.height}",
        )
    return None


def _read_pair(pair: _Pair, num_classes: int, colors: ColorTable | None = None,
               ignored: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    bgr = cv2.imread(str(pair.image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise _Unreadable(pair.image, "cannot decode image")
    if colors is not None:
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), _read_color_labels(pair, bgr.shape[:2], colors)
    labels = cv2.imread(str(pair.labels), cv2.IMREAD_UNCHANGED)
    if labels is None or labels.ndim != 2:
        raise _Unreadable(pair.labels, "cannot decode label map as single-channel class indices")
    if labels.shape != bgr.shape[:2]:
        raise _Unreadable(
            pair.labels,
            f"label map is {labels.shape[1]}x{labels.shape[0]} but its image is {bgr.shape[1]}x{bgr.shape[0]}",
        )
    if ignored:
        labels = np.where(np.isin(labels, ignored), IGNORE_INDEX, labels)
    bad = (labels >= num_classes) & (labels != IGNORE_INDEX)
    if bad.any():
        values = np.unique(labels[bad])[:5].tolist()
        raise _Unreadable(
            pair.labels, f"label values {values} outside 0..{num_classes - 1} and {IGNORE_INDEX}"
        )
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), labels.astype(np.uint8)


def _read_color_labels(pair: _Pair, image_hw: tuple[int, int], colors: ColorTable) -> np.ndarray:
    bgr = cv2.imread(str(pair.labels), cv2.IMREAD_COLOR)
    if bgr is None:
        raise _Unreadable(pair.labels, "cannot decode label map")
    if bgr.shape[:2] != image_hw:
        raise _Unreadable(
            pair.labels,
            f"label map is {bgr.shape[1]}x{bgr.shape[0]} but its image is {image_hw[1]}x{image_hw[0]}",
        )
    labels, unknown = colors.decode(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    if unknown:
        raise _Unreadable(pair.labels, f"label colours {unknown} are not in {colors.source}")
    return labels


def _listing(folder: Path, limit: int = 12) -> str:
    """What is in a folder, for error messages."""
    if not folder.exists():
        return "the path does not exist"
    if not folder.is_dir():
        return "a file, not a folder"
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir())
    if not names:
        return "an empty folder"
    more = f", ... ({len(names) - limit} more)" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _pairs(images: list[Path], label_of) -> tuple[list[_Pair], list[tuple[str, str]]]:
    """(image, label map) pairs, and the images without a label map as skipped entries."""
    pairs, skipped = [], []
    for image in images:
        labels = label_of(image)
        if labels.is_file():
            pairs.append(_Pair(image, labels))
        else:
            skipped.append((str(image), f"no label map {labels}"))
    return pairs, skipped


def _holdout_slices(n: int) -> dict[str, slice]:
    """Block split of n sorted items: train first, then val, then test (10% each, at least one)."""
    k = max(1, round(SDD_HOLDOUT_SHARE * n)) if n >= 3 else 0
    return {"train": slice(0, n - 2 * k), "val": slice(n - 2 * k, n - k), "test": slice(n - k, n)}


#: Folders under `sdd:PATH` where the data set's own folders may be (Kaggle's copy nests them).
SDD_LAYOUTS = (".", "semantic_drone_dataset", "dataset/semantic_drone_dataset")
#: The original release: images, RGB label maps and the class table (name, r, g, b rows).
SDD_ORIGINAL_IMAGES = Path("training_set/images")
SDD_ORIGINAL_LABELS = Path("training_set/gt/semantic/label_images")
SDD_CLASS_TABLE_PLACES = (Path("training_set/gt/semantic"), Path("training_set"), Path("."))
SDD_CLASS_TABLE_GLOB = "class_dict*.csv"
#: The class table's row for pixels the annotators did not agree on: not a class of the 23
#: (`SDD_CLASSES`), so its pixels are ignored. Kaggle's index files give it the value 23.
SDD_CONFLICTING = "conflicting"
SDD_CONFLICTING_INDEX = len(SDD_CLASSES)


def read_class_table(path: Path) -> tuple[tuple[str, ...], ColorTable]:
    """A `class_dict.csv`: an optional header row (`name, r, g, b` or `class, r, g, b`), then
    `name, r, g, b` per class in index order.
    A row named `conflicting` maps to IGNORE_INDEX. Raises DatasetError saying what is wrong."""
    try:
        rows = [[cell.strip() for cell in row] for row in csv.reader(path.read_text().splitlines())]
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise DatasetError(f"cannot read the class table {path}: {error}") from None
    rows = [row for row in rows if any(row)]
    if rows and [cell.lower() for cell in rows[0][1:]] == ["r", "g", "b"]:  # a header: name (or class), r, g, b
        rows = rows[1:]
    names: list[str] = []
    keys: list[int] = []
    indices: list[int] = []
    for number, row in enumerate(rows, 1):
        try:
            if len(row) != 4 or not row[0]:
                raise ValueError
            r, g, b = (int(cell) for cell in row[1:])
            if not all(0 <= c <= 255 for c in (r, g, b)):
                raise ValueError
        except ValueError:
            raise DatasetError(f"class table {path}, row {number}: expected name, r, g, b (0..255), got {row}") from None
        key = r << 16 | g << 8 | b
        if key in keys:
            raise DatasetError(f"class table {path}: colour ({r}, {g}, {b}) of {row[0]!r} is given twice")
        keys.append(key)
        if row[0] == SDD_CONFLICTING:
            indices.append(IGNORE_INDEX)
        else:
            indices.append(len(names))
            names.append(row[0])
    if not 1 <= len(names) < IGNORE_INDEX:
        raise DatasetError(f"class table {path} names {len(names)} classes; expected 1..{IGNORE_INDEX - 1}")
    order = np.argsort(keys)
    table = ColorTable(np.asarray(keys, np.int64)[order], np.asarray(indices, np.uint8)[order], str(path))
    return tuple(names), table


def _sdd_kaggle(path: Path, split: str) -> FolderDataset | None:
    root = next(
        (
            path / sub
            for sub in SDD_LAYOUTS
            if (path / sub / "original_images").is_dir() and (path / sub / "label_images_semantic").is_dir()
        ),
        None,
    )
    if root is None:
        return None
    images = _images_in(root / "original_images")
    if not images:
        raise DatasetError(
            f"sdd:{path}: expected original_images/*.jpg; found: {_listing(root / 'original_images')}"
        )
    images = images[_holdout_slices(len(images))[split]]
    pairs, skipped = _pairs(images, lambda image: root / "label_images_semantic" / f"{image.stem}.png")
    return FolderDataset(f"sdd:{path}", pairs, SDD_CLASSES, CameraSetup(), SDD_NOMINAL_GEO, skipped,
                         ignored=(SDD_CONFLICTING_INDEX,))


def _sdd_original(path: Path, split: str) -> FolderDataset | None:
    root = next((path / sub for sub in SDD_LAYOUTS if (path / sub / SDD_ORIGINAL_IMAGES).is_dir()), None)
    if root is None:
        return None
    if not (root / SDD_ORIGINAL_LABELS).is_dir():
        raise DatasetError(
            f"sdd:{path}: expected the RGB label maps in {root / SDD_ORIGINAL_LABELS} next to "
            f"{root / SDD_ORIGINAL_IMAGES}; found in {root / 'training_set'}: {_listing(root / 'training_set')}"
        )
    tables = [table for place in SDD_CLASS_TABLE_PLACES for table in sorted((root / place).glob(SDD_CLASS_TABLE_GLOB))]
    if not tables:
        raise DatasetError(
            f"sdd:{path}: no class table ({SDD_CLASS_TABLE_GLOB}: name, r, g, b rows) in "
            f"{', '.join(str(root / place) for place in SDD_CLASS_TABLE_PLACES)}"
        )
    class_names, colors = read_class_table(tables[0])
    images = _images_in(root / SDD_ORIGINAL_IMAGES)
    if not images:
        raise DatasetError(f"sdd:{path}: expected {SDD_ORIGINAL_IMAGES}/*.jpg; found: "
                           f"{_listing(root / SDD_ORIGINAL_IMAGES)}")
    images = images[_holdout_slices(len(images))[split]]
    pairs, skipped = _pairs(images, lambda image: root / SDD_ORIGINAL_LABELS / f"{image.stem}.png")
    return FolderDataset(f"sdd:{path}", pairs, class_names, CameraSetup(), SDD_NOMINAL_GEO, skipped, colors)


def open_sdd(path: Path, split: str) -> FolderDataset:
    """The Semantic Drone Dataset under `path` (or its `semantic_drone_dataset/` subfolder), in
    Kaggle's layout or the original release's."""
    dataset = _sdd_kaggle(path, split)
    if dataset is None:  # not `or`: a data set of no scenes (an empty split) is falsy
        dataset = _sdd_original(path, split)
    if dataset is None:
        raise DatasetError(
            f"sdd:{path} is not a Semantic Drone Dataset folder: expected original_images/*.jpg and "
            f"label_images_semantic/*.png, or {SDD_ORIGINAL_IMAGES}/*.jpg and {SDD_ORIGINAL_LABELS}/*.png "
            f"(in it or in {' or '.join(SDD_LAYOUTS[1:])}/); found: {_listing(path)}"
        )
    return dataset


def open_floodnet(path: Path, split: str) -> FolderDataset:
    """FloodNet under `path`: `<split>/<split>-org-img/` (or `<split>-org-img/`) with its labels."""
    candidates = (path / split, path)
    root = next((c for c in candidates if (c / f"{split}-org-img").is_dir()), None)
    if root is None:
        raise DatasetError(
            f"floodnet:{path} has no {split} split: expected {split}/{split}-org-img/*.jpg and "
            f"{split}/{split}-label-img/*_lab.png (or both folders directly in it); found: {_listing(path)}"
        )
    label_dir = root / f"{split}-label-img"
    if not label_dir.is_dir():
        raise DatasetError(
            f"floodnet:{path}: expected {label_dir} next to {root / f'{split}-org-img'}; found: {_listing(root)}"
        )
    pairs, skipped = _pairs(
        _images_in(root / f"{split}-org-img"), lambda image: label_dir / f"{image.stem}_lab.png"
    )
    return FolderDataset(
        f"floodnet:{path}", pairs, FLOODNET_CLASSES, CameraSetup.floodnet(), FLOODNET_NOMINAL_GEO, skipped
    )


def _synthetic_from_spec(kind: str, rest: str, split: str) -> SyntheticDataset:
    parts = rest.split(":") if rest else []
    if len(parts) > 2 or not all(p.isdigit() for p in parts):
        raise DatasetError(
            f"{kind} spec must be {kind}[:SEED[:N]] with non-negative integers, got '{kind}:{rest}'"
        )
    seed = int(parts[0]) if parts else DEFAULT_SYNTHETIC_SEED
    length = int(parts[1]) if len(parts) == 2 else None
    world = next(world for world, spec in SYNTHETIC_SPEC_OF_WORLD.items() if spec == kind)
    return SyntheticDataset(seed, split, length, world=world)


def open_dataset(spec: str, split: str) -> Dataset:
    """The `split` ("train", "val" or "test") of the data set named by `spec` (see module doc)."""
    if split not in SPLITS:
        raise DatasetError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    kind, _, rest = spec.partition(":")
    if kind in SYNTHETIC_SPEC_OF_WORLD.values():
        return _synthetic_from_spec(kind, rest, split)
    if kind in ("sdd", "floodnet") and rest:
        path = Path(rest).expanduser()
        return open_sdd(path, split) if kind == "sdd" else open_floodnet(path, split)
    raise DatasetError(
        f"unknown data set spec {spec!r}; expected synthetic[:SEED[:N]], districts[:SEED[:N]], sdd:PATH or "
        "floodnet:PATH"
    )
