"""The SkySeg messages: PatchRequest, RefinementResult, BnStats, and BnAggregate (the star
BN topology's, `--bn-topology star`).

Each message is a frozen dataclass whose constructor checks and canonicalises its fields (plain
Python types, tuples, exact array dtypes and matching shapes), so an invalid message cannot be
built on either side of the wire. Checks that need the receiver's context (number of classes, the
local BN layout) or a pass over the array contents happen in `codec.decode`.

Wire mapping (see docs/wire-format.md): `frame_id` is a common header field; the names in
`ARRAYS` go to the data section in that order; every other field goes to the header's `body` map
under its own name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from skyseg_edge.protocol.fields import (
    as_array,
    as_float,
    as_int,
    as_int_tuple,
    as_sequence,
    as_text,
)

#: Data bytes per refined pixel: int16 label + float32 probability (paper; DESIGN section 1).
RESULT_BYTES_PER_PIXEL = 6
#: BN channels of the paper's DeepLabv3+ / MobileNetV2 follower (paper; DESIGN section 1).
PAPER_BN_CHANNELS = 17_872
#: Data bytes per BN channel: fp16 mean + fp16 variance (paper; DESIGN section 1).
BN_BYTES_PER_CHANNEL = 4
#: The paper's data bytes per message in its SDD setting: a 600x400 result (1,440,000) and one
#: BN-stat payload to one peer (71,488).
PAPER_RESULT_BYTES = 600 * 400 * RESULT_BYTES_PER_PIXEL
PAPER_BNSTATS_BYTES = PAPER_BN_CHANNELS * BN_BYTES_PER_CHANNEL

LABEL_DTYPE = np.dtype("<i2")
PROBABILITY_DTYPE = np.dtype("<f4")
BN_DTYPE = np.dtype("<f2")

#: Bounds on free-form fields, far above what the nodes send (a result carries about 8 timings).
MAX_TIMINGS = 32
MAX_TIMING_NAME_CHARS = 64
MAX_FINGERPRINT_CHARS = 128

#: Bound on the followers named in one patch request, far above any swarm the nodes run.
MAX_PARTICIPANTS = 256

MAX_LATITUDE_DEG = 90.0
MAX_LONGITUDE_DEG = 180.0


def _set(message: object, name: str, value: object) -> None:
    """Store a canonicalised value on a frozen dataclass during `__post_init__`."""
    object.__setattr__(message, name, value)


def _gps_corner(value: object, name: str) -> tuple[float, float]:
    lat, lon = as_sequence(value, name, 2)
    return (
        as_float(lat, f"{name}.lat", minimum=-MAX_LATITUDE_DEG, maximum=MAX_LATITUDE_DEG),
        as_float(lon, f"{name}.lon", minimum=-MAX_LONGITUDE_DEG, maximum=MAX_LONGITUDE_DEG),
    )


def _gps_corners(value: object) -> tuple[tuple[float, float], ...]:
    corners = as_sequence(value, "box_gps", 4)
    return tuple(_gps_corner(corner, f"box_gps[{i}]") for i, corner in enumerate(corners))


def _timings(value: object) -> dict[str, float]:
    if not isinstance(value, dict):
        raise TypeError(f"timings_ms must be a dict, got {type(value).__name__}")
    if len(value) > MAX_TIMINGS:
        raise ValueError(f"timings_ms has {len(value)} entries, at most {MAX_TIMINGS} allowed")
    timings = {}
    for stage, ms in value.items():
        as_text(stage, "timings_ms key", max_chars=MAX_TIMING_NAME_CHARS)
        timings[stage] = as_float(ms, f"timings_ms[{stage!r}]", minimum=0.0)
    return timings


def _participants(value: object, follower_id: int) -> tuple[int, ...]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise TypeError(f"participants must be a sequence of follower ids, got {type(value).__name__}")
    if len(value) > MAX_PARTICIPANTS:
        raise ValueError(f"participants names {len(value)} followers, at most {MAX_PARTICIPANTS} allowed")
    ids = tuple(as_int(item, f"participants[{i}]") for i, item in enumerate(value))
    if len(set(ids)) != len(ids):
        raise ValueError(f"participants {ids} repeats a follower")
    if ids and follower_id not in ids:
        raise ValueError(f"participants {ids} do not include the addressee, follower {follower_id}")
    return ids


def _patch_on_grid(patch: tuple[int, ...], grid: tuple[int, ...]) -> None:
    if not (patch[0] < grid[0] and patch[1] < grid[1]):
        raise ValueError(f"patch {patch} lies outside the {grid[0]}x{grid[1]} grid")


@dataclass(frozen=True)
class PatchRequest:
    """Leader -> follower: refine one patch of frame `frame_id`.

    `patch` is (row, col) on the selection grid of (rows, cols) `grid`. `box` is the patch in
    scene pixel coordinates (x0, y0, x1, y1), half-open; `box_gps` is the same box as four
    (lat, lon) corners in degrees, in the order (x0, y0), (x1, y0), (x1, y1), (x0, y1).
    `scene_index` names the data-set scene, so the follower can reproduce the capture at
    `capture_hw` = (height, width). `deadline_device_ms` is on the emulated device clock.
    `participants` are the ids of every follower that refines this frame: each shares its BN
    statistics of the frame with the others, and waits for theirs before its next frame.
    """

    MSG_TYPE: ClassVar[str] = "patch_request"
    ARRAYS: ClassVar[dict[str, tuple[np.dtype, int]]] = {}

    frame_id: int
    follower_id: int
    scene_index: int
    patch: tuple[int, int]
    grid: tuple[int, int]
    box: tuple[int, int, int, int]
    box_gps: tuple[tuple[float, float], ...]
    capture_hw: tuple[int, int]
    deadline_device_ms: float
    participants: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        _set(self, "frame_id", as_int(self.frame_id, "frame_id"))
        _set(self, "follower_id", as_int(self.follower_id, "follower_id"))
        _set(self, "scene_index", as_int(self.scene_index, "scene_index"))
        _set(self, "patch", as_int_tuple(self.patch, "patch", 2))
        _set(self, "grid", as_int_tuple(self.grid, "grid", 2, minimum=1))
        _patch_on_grid(self.patch, self.grid)
        box = as_int_tuple(self.box, "box", 4)
        if not (box[0] < box[2] and box[1] < box[3]):
            raise ValueError(f"box {box} must have x0 < x1 and y0 < y1")
        _set(self, "box", box)
        _set(self, "box_gps", _gps_corners(self.box_gps))
        _set(self, "capture_hw", as_int_tuple(self.capture_hw, "capture_hw", 2, minimum=1))
        _set(self, "deadline_device_ms", as_float(self.deadline_device_ms, "deadline_device_ms", minimum=0.0))
        _set(self, "participants", _participants(self.participants, self.follower_id))

    @property
    def data_bytes(self) -> int:
        """A patch request carries no arrays."""
        return 0


@dataclass(frozen=True, eq=False)
class RefinementResult:
    """Follower -> leader: the refined patch `patch` = (row, col) of frame `frame_id`.

    `labels` int16 (H, W) are class ids; `probabilities` float32 (H, W) are the probability of
    the chosen class. Data bytes are exactly H * W * 6. `timings_ms` maps a follower stage to
    milliseconds, one entry per clock (e.g. `capture_wall_ms`, `inference_device_ms`).
    """

    MSG_TYPE: ClassVar[str] = "result"
    #: Data-section order: largest item size first, so every array is naturally aligned.
    ARRAYS: ClassVar[dict[str, tuple[np.dtype, int]]] = {
        "probabilities": (PROBABILITY_DTYPE, 2),
        "labels": (LABEL_DTYPE, 2),
    }

    frame_id: int
    follower_id: int
    patch: tuple[int, int]
    labels: np.ndarray
    probabilities: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _set(self, "frame_id", as_int(self.frame_id, "frame_id"))
        _set(self, "follower_id", as_int(self.follower_id, "follower_id"))
        _set(self, "patch", as_int_tuple(self.patch, "patch", 2))
        as_array(self.labels, "labels", LABEL_DTYPE, 2)
        as_array(self.probabilities, "probabilities", PROBABILITY_DTYPE, 2)
        if self.labels.shape != self.probabilities.shape:
            raise ValueError(
                f"labels {self.labels.shape} and probabilities {self.probabilities.shape} differ in shape"
            )
        _set(self, "timings_ms", _timings(self.timings_ms))

    @property
    def hw(self) -> tuple[int, int]:
        """(height, width) of the refined patch."""
        return self.labels.shape

    @property
    def data_bytes(self) -> int:
        return self.labels.nbytes + self.probabilities.nbytes


class _Statistics:
    """What BnStats and BnAggregate share: `means` and `variances`, float16 (C,), one entry per
    BN channel in the layout `layout_fingerprint`."""

    layout_fingerprint: str
    means: np.ndarray
    variances: np.ndarray

    def _check_statistics(self) -> None:
        as_text(self.layout_fingerprint, "layout_fingerprint", max_chars=MAX_FINGERPRINT_CHARS)
        as_array(self.means, "means", BN_DTYPE, 1)
        as_array(self.variances, "variances", BN_DTYPE, 1)
        if self.means.shape != self.variances.shape:
            raise ValueError(
                f"means ({self.means.size}) and variances ({self.variances.size}) differ in length"
            )

    @property
    def channels(self) -> int:
        return self.means.size

    @property
    def data_bytes(self) -> int:
        return self.means.nbytes + self.variances.nbytes


@dataclass(frozen=True, eq=False)
class BnStats(_Statistics):
    """Follower -> follower: BN statistics of `sender_id` after adapting on frame `frame_id`.

    `means` and `variances` are float16 (C,), one entry per BN channel in the model's layout,
    identified by `layout_fingerprint`. C = 17,872 for the paper's model (71,488 data bytes).
    """

    MSG_TYPE: ClassVar[str] = "bnstats"
    ARRAYS: ClassVar[dict[str, tuple[np.dtype, int]]] = {
        "means": (BN_DTYPE, 1),
        "variances": (BN_DTYPE, 1),
    }

    frame_id: int
    sender_id: int
    layout_fingerprint: str
    means: np.ndarray
    variances: np.ndarray

    def __post_init__(self) -> None:
        _set(self, "frame_id", as_int(self.frame_id, "frame_id"))
        _set(self, "sender_id", as_int(self.sender_id, "sender_id"))
        self._check_statistics()


def _contributors(value: object, follower_id: int) -> tuple[int, ...]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise TypeError(f"contributors must be a sequence of follower ids, got {type(value).__name__}")
    if not 0 < len(value) <= MAX_PARTICIPANTS:
        raise ValueError(f"contributors names {len(value)} followers, 1 to {MAX_PARTICIPANTS} allowed")
    ids = tuple(as_int(item, f"contributors[{i}]", minimum=1) for i, item in enumerate(value))
    if list(ids) != sorted(set(ids)):
        raise ValueError(f"contributors {ids} are not distinct ids in ascending order")
    if follower_id in ids:
        raise ValueError(f"contributors {ids} include the addressee, follower {follower_id}")
    return ids


@dataclass(frozen=True, eq=False)
class BnAggregate(_Statistics):
    """Leader -> follower (star BN topology): the mean of the BN statistics of frame `frame_id`
    that `contributors` (ascending follower ids, never the addressee `follower_id`) shared with
    the leader.

    `means` and `variances` are float16 (C,) in the layout `layout_fingerprint`, as in BnStats
    (71,488 data bytes for the paper's model). The follower weighs them as len(contributors)
    peers' statistics (`adapt.star`).
    """

    MSG_TYPE: ClassVar[str] = "bnaggregate"
    ARRAYS: ClassVar[dict[str, tuple[np.dtype, int]]] = BnStats.ARRAYS

    frame_id: int
    follower_id: int
    contributors: tuple[int, ...]
    layout_fingerprint: str
    means: np.ndarray
    variances: np.ndarray

    def __post_init__(self) -> None:
        _set(self, "frame_id", as_int(self.frame_id, "frame_id"))
        _set(self, "follower_id", as_int(self.follower_id, "follower_id"))
        _set(self, "contributors", _contributors(self.contributors, self.follower_id))
        self._check_statistics()


@dataclass(frozen=True)
class BnCall:
    """Leader -> follower (star BN topology): send your BN statistics of frame `frame_id` now.

    The leader calls a frame's participants once the frame's results are in (or its deadline
    passed), so that their statistics never share the leader's radio with a result of the same
    frame (`nodes/bn_hub.py`). It carries no arrays.
    """

    MSG_TYPE: ClassVar[str] = "bncall"
    ARRAYS: ClassVar[dict[str, tuple[np.dtype, int]]] = {}

    frame_id: int
    follower_id: int

    def __post_init__(self) -> None:
        _set(self, "frame_id", as_int(self.frame_id, "frame_id"))
        _set(self, "follower_id", as_int(self.follower_id, "follower_id", minimum=1))

    @property
    def data_bytes(self) -> int:
        """A call carries no arrays."""
        return 0


Message = PatchRequest | RefinementResult | BnStats | BnAggregate | BnCall

#: Message classes by their wire `msg_type`.
MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.MSG_TYPE: cls for cls in (PatchRequest, RefinementResult, BnStats, BnAggregate, BnCall)
}
