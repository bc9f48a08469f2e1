"""Geometry of a synthetic aerial scene: water, roads, lots, buildings, pools, trees and vehicles.

Plain geometry in scene pixels (x east, y south), decided by an explicit `numpy.random.Generator`;
`painting` turns it into an image and a label map. Sizes are given in metres and become pixels
through the ground sample distance, so a larger scene holds more objects of the same pixel size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

#: Occupancy is tracked on a grid this many times coarser than the scene (cheap overlap tests).
OCCUPANCY_SCALE = 4

# Object sizes in metres: typical suburban values (lane 3-3.7 m; car 3.8-5.4 m x 1.7-2.1 m;
# detached house 9-19 m; backyard pool 4-12 m; tree crown radius 2-6 m; block 55-95 m).
MAIN_ROAD_WIDTH_M = (8.0, 11.0)
STREET_WIDTH_M = (5.5, 7.5)
BLOCK_SPACING_M = (55.0, 95.0)
HOUSE_SIZE_M = (9.0, 19.0)
HOUSE_SETBACK_M = (5.0, 10.0)
LOT_GAP_M = (3.0, 9.0)
COMMERCIAL_SIZE_M = (22.0, 50.0)
PARKING_STALL_M = (2.7, 5.5)
POOL_SIZE_M = (4.0, 12.0)
POOL_COPING_M = 0.9
DRIVEWAY_WIDTH_M = 3.5
SIDEWALK_WIDTH_M = 1.5
VERGE_WIDTH_M = (0.8, 2.5)
SHED_SIZE_M = (2.5, 5.0)
SHED_HEIGHT_M = 2.5
SHED_RATE = 0.25
CAR_LENGTH_M = (3.8, 5.4)
CAR_WIDTH_M = (1.7, 2.1)
CROWN_RADIUS_M = (2.0, 5.5)
BUILDING_HEIGHT_M = (3.5, 9.0)
TREE_HEIGHT_M = (5.0, 14.0)
RIVER_WIDTH_M = (14.0, 40.0)
FIELD_SIZE_M = (50.0, 160.0)
FIELD_ROW_M = (1.2, 3.5)
#: Cars per metre of street (both lanes together) in a busy scene.
TRAFFIC_PER_M = 1.0 / 35.0

#: Roof colours (RGB albedo): terracotta, dark grey shingle, brown shingle, light grey, slate
#: blue, weathered green metal.
ROOF_COLORS = (
    (165, 82, 58),
    (74, 74, 78),
    (110, 84, 64),
    (158, 156, 150),
    (86, 96, 112),
    (96, 118, 98),
)
#: Flat commercial roofs: white membrane, light grey gravel, dark tar.
FLAT_ROOF_COLORS = ((208, 208, 204), (168, 166, 160), (92, 92, 96))
#: Car paints by rough market share: white, black, grey, silver, blue, red, beige, green.
CAR_COLORS = (
    (232, 232, 230),
    (28, 28, 32),
    (112, 114, 118),
    (182, 184, 188),
    (36, 58, 120),
    (165, 28, 30),
    (196, 180, 150),
    (40, 80, 52),
)
CAR_COLOR_WEIGHTS = (0.26, 0.2, 0.16, 0.12, 0.1, 0.09, 0.04, 0.03)


@dataclass(frozen=True)
class Road:
    """A strip along a polyline `(N, 2)`, `width_px` wide: a road (`main` roads carry centre
    markings), and also the shape of rivers and sidewalks."""

    points: np.ndarray
    width_px: float
    main: bool


@dataclass(frozen=True)
class Building:
    """Rectangles `(4, 2)` that make one footprint (one, or two for an L), with roof and height."""

    parts: tuple[np.ndarray, ...]
    height_px: float
    roof: str
    color: tuple[float, float, float]


@dataclass(frozen=True)
class Vehicle:
    """A car: corners `(4, 2)` back-left, front-left, front-right, back-right."""

    corners: np.ndarray
    color: tuple[float, float, float]


@dataclass(frozen=True)
class Crown:
    """A tree crown disc seen from above."""

    x: float
    y: float
    radius_px: float
    height_px: float
    color: tuple[float, float, float]


@dataclass(frozen=True)
class Field:
    """A farm field `(4, 2)` with rows along `angle_rad`: `ploughed` (bare) or a crop."""

    corners: np.ndarray
    angle_rad: float
    length_px: float
    width_px: float
    row_px: float
    ploughed: bool


@dataclass
class Layout:
    """All objects of one scene."""

    hw: tuple[int, int]
    rivers: list[Road] = field(default_factory=list)
    ponds: list[np.ndarray] = field(default_factory=list)
    roads: list[Road] = field(default_factory=list)
    lots: list[np.ndarray] = field(default_factory=list)
    stall_lines: list[np.ndarray] = field(default_factory=list)
    driveways: list[np.ndarray] = field(default_factory=list)
    sidewalks: list[Road] = field(default_factory=list)
    buildings: list[Building] = field(default_factory=list)
    pools: list[np.ndarray] = field(default_factory=list)
    vehicles: list[Vehicle] = field(default_factory=list)
    crowns: list[Crown] = field(default_factory=list)
    fields: list[Field] = field(default_factory=list)


def rotated_rect(centre, length: float, width: float, angle: float) -> np.ndarray:
    """Corners `(4, 2)` of a rectangle centred at `centre` with `length` along `angle` (rad)."""
    u = np.array([math.cos(angle), math.sin(angle)])
    v = np.array([-u[1], u[0]])
    c = np.asarray(centre, dtype=float)
    hl, hw = length / 2.0, width / 2.0
    return np.stack([c - hl * u - hw * v, c + hl * u - hw * v, c + hl * u + hw * v, c - hl * u + hw * v])


class Occupancy:
    """A coarse mask of ground already taken, for rejecting overlapping objects."""

    def __init__(self, hw: tuple[int, int]):
        self.mask = np.zeros((hw[0] // OCCUPANCY_SCALE + 1, hw[1] // OCCUPANCY_SCALE + 1), np.uint8)

    def _roi(self, polygon: np.ndarray, margin_px: float):
        """(window into the mask, local polygon mask) for the part of `polygon` in the scene."""
        pts = polygon / OCCUPANCY_SCALE
        m = int(math.ceil(margin_px / OCCUPANCY_SCALE))
        x0, y0 = np.floor(pts.min(0)).astype(int) - m
        x1, y1 = np.ceil(pts.max(0)).astype(int) + m + 1
        local = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(local, np.round(pts - (x0, y0)).astype(np.int32), 1)
        if m:
            local = cv2.dilate(local, np.ones((2 * m + 1, 2 * m + 1), np.uint8))
        h, w = self.mask.shape
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        inside = x0 >= 0 and y0 >= 0 and x1 <= w and y1 <= h
        local = local[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
        return (slice(cy0, cy1), slice(cx0, cx1)), local, inside

    def is_free(self, polygon: np.ndarray, margin_px: float = 0.0, may_leave_scene: bool = False) -> bool:
        """Whether a convex polygon (grown by `margin_px`) lies on free ground in the scene."""
        window, local, inside = self._roi(polygon, margin_px)
        if not (inside or may_leave_scene):
            return False
        return not np.any(self.mask[window] & local)

    def take(self, polygon: np.ndarray) -> None:
        window, local, _ = self._roi(polygon, 0.0)
        self.mask[window] |= local

    def take_line(self, line: Road) -> None:
        pts = np.round(line.points / OCCUPANCY_SCALE).astype(np.int32)
        cv2.polylines(self.mask, [pts], False, 1, max(1, int(line.width_px / OCCUPANCY_SCALE) + 2))

    def free_at(self, xy: np.ndarray) -> np.ndarray:
        """For points `(N, 2)`: True where the ground is free (points outside count as taken)."""
        ij = np.floor(xy / OCCUPANCY_SCALE).astype(int)
        inside = (
            (ij[:, 0] >= 0)
            & (ij[:, 1] >= 0)
            & (ij[:, 0] < self.mask.shape[1])
            & (ij[:, 1] < self.mask.shape[0])
        )
        free = np.zeros(len(xy), bool)
        free[inside] = self.mask[ij[inside, 1], ij[inside, 0]] == 0
        return free


def segments(line: Road):
    """(start `(2,)`, unit direction `(2,)`, length, angle) for each straight piece of a line."""
    for p0, p1 in zip(line.points[:-1], line.points[1:]):
        d = p1 - p0
        length = float(np.hypot(*d))
        if length > 1e-6:
            yield p0, d / length, length, math.atan2(d[1], d[0])


def _wobbly_line(rng, start, end, wobble_px: float, n_points: int = 24) -> np.ndarray:
    """Points `(n, 2)` from `start` to `end` with a smooth sideways wobble that vanishes at both ends."""
    t = np.linspace(0.0, 1.0, n_points)
    start, end = np.asarray(start, float), np.asarray(end, float)
    direction = end - start
    normal = np.array([-direction[1], direction[0]]) / max(float(np.hypot(*direction)), 1e-9)
    offset = sum(rng.normal(0, wobble_px / k) * np.sin(np.pi * k * t) for k in (1, 2, 3))
    return start + t[:, None] * direction + offset[:, None] * normal


def _edge_point(rng, hw, side: int) -> np.ndarray:
    h, w = hw
    s = rng.uniform(0.1, 0.9)
    margin = 40.0
    return np.array([(s * w, -margin), (w + margin, s * h), (s * w, h + margin), (-margin, s * h)][side])


def crossing_line(rng, hw, wobble_px: float) -> np.ndarray:
    """A wobbly line `(N, 2)` entering the scene on one side and leaving on another."""
    side = int(rng.integers(4))
    other = (side + int(rng.choice([1, 2, 2, 3]))) % 4
    return _wobbly_line(rng, _edge_point(rng, hw, side), _edge_point(rng, hw, other), wobble_px)


def blob_polygon(rng, centre, radius_px: float, n_points: int = 28, roughness: float = 0.25) -> np.ndarray:
    """A star-shaped irregular blob `(n, 2)` (ponds)."""
    angles = np.linspace(0, 2 * np.pi, n_points, endpoint=False)
    radii = np.ones(n_points)
    for k in (2, 3, 5):
        radii += roughness / k * 2 * np.sin(k * angles + rng.uniform(0, 2 * np.pi))
    radii *= radius_px
    return np.asarray(centre) + np.stack([np.cos(angles), np.sin(angles)], 1) * radii[:, None]


def add_water(rng, layout: Layout, occ: Occupancy, gsd_m: float, river: bool, n_ponds: int) -> None:
    """Rivers and ponds (permanent water)."""
    hw = layout.hw
    if river:
        width = rng.uniform(*RIVER_WIDTH_M) / gsd_m
        layout.rivers.append(Road(crossing_line(rng, hw, 0.12 * max(hw)), width, main=False))
    for _ in range(n_ponds):
        centre = rng.uniform(0.1, 0.9, 2) * (hw[1], hw[0])
        layout.ponds.append(blob_polygon(rng, centre, rng.uniform(12, 35) / gsd_m))
    for line in layout.rivers:
        occ.take_line(line)
    for pond in layout.ponds:
        occ.take(cv2.convexHull(pond.astype(np.float32))[:, 0].astype(float))


def add_fields(rng, layout: Layout, occ: Occupancy, gsd_m: float, count: int) -> None:
    """Rectangular farm fields on free ground (placed before houses, after roads)."""
    h, w = layout.hw
    for _ in range(count):
        for _attempt in range(8):
            size = rng.uniform(*FIELD_SIZE_M, 2) / gsd_m
            angle = rng.uniform(0, np.pi)
            corners = rotated_rect(rng.uniform(0, 1, 2) * (w, h), size[0], size[1], angle)
            if occ.is_free(corners, 2 / gsd_m, may_leave_scene=True):
                row = rng.uniform(*FIELD_ROW_M) / gsd_m
                layout.fields.append(Field(corners, angle, size[0], size[1], row, bool(rng.random() < 0.45)))
                occ.take(corners)
                break


def street_grid(rng, hw, gsd_m: float, extent: float) -> list[Road]:
    """A rotated grid of residential streets covering about `extent` (0..1) of the scene."""
    h, w = hw
    angle = rng.uniform(0, np.pi / 2)
    u = np.array([math.cos(angle), math.sin(angle)])
    v = np.array([-u[1], u[0]])
    centre = np.array([rng.uniform(0.3, 0.7) * w, rng.uniform(0.3, 0.7) * h])
    half = 0.5 * math.sqrt(extent) * math.hypot(h, w) * rng.uniform(0.7, 1.3, 2)
    width = rng.uniform(*STREET_WIDTH_M) / gsd_m
    block_long, block_short = rng.uniform(*BLOCK_SPACING_M, 2) / gsd_m * (1.8, 1.0)
    roads = []
    # Long blocks between the streets along u, shorter ones between the cross streets along v.
    for along, across, spacing, reach, span in (
        (u, v, block_short, half[0], half[1]),
        (v, u, block_long, half[1], half[0]),
    ):
        for offset in np.arange(-span + rng.uniform(0, spacing), span, spacing):
            if rng.random() < 0.12:
                continue
            a0 = -reach * (rng.uniform(0.3, 0.9) if rng.random() < 0.3 else 1.0)
            a1 = reach * (rng.uniform(0.3, 0.9) if rng.random() < 0.3 else 1.0)
            p0 = centre + offset * across + a0 * along
            p1 = centre + offset * across + a1 * along
            roads.append(Road(np.stack([p0, p1]), width, main=False))
    return roads


def add_roads(
    rng, layout: Layout, occ: Occupancy, gsd_m: float, n_main: int, grid_extent: float, sidewalks: bool
) -> None:
    """Main roads across the scene and a street grid; streets may have sidewalks beyond a verge."""
    hw = layout.hw
    for _ in range(n_main):
        width = rng.uniform(*MAIN_ROAD_WIDTH_M) / gsd_m
        layout.roads.append(Road(crossing_line(rng, hw, 0.05 * max(hw)), width, main=True))
    if grid_extent > 0:
        layout.roads.extend(street_grid(rng, hw, gsd_m, grid_extent))
    for road in layout.roads:
        occ.take_line(road)
    if sidewalks:
        add_sidewalks(rng, layout, gsd_m)


def add_sidewalks(rng, layout: Layout, gsd_m: float) -> None:
    """A sidewalk on both sides of every street (not main roads), beyond a verge."""
    verge_px = rng.uniform(*VERGE_WIDTH_M) / gsd_m
    walk_px = SIDEWALK_WIDTH_M / gsd_m
    for road in layout.roads:
        if not road.main:
            layout.sidewalks.extend(_parallels(road, road.width_px / 2 + verge_px + walk_px / 2, walk_px))


def _parallels(road: Road, offset_px: float, width_px: float) -> list[Road]:
    """Two straight strips of `width_px` on both sides of a straight road, `offset_px` from its axis."""
    (p0, p1) = road.points[0], road.points[-1]
    d = (p1 - p0) / max(float(np.hypot(*(p1 - p0))), 1e-9)
    n = np.array([-d[1], d[0]]) * offset_px
    return [
        Road(np.stack([p0 + n, p1 + n]), width_px, main=False),
        Road(np.stack([p0 - n, p1 - n]), width_px, main=False),
    ]


def _pick(rng, options, weights=None):
    index = rng.choice(len(options), p=None if weights is None else np.asarray(weights) / np.sum(weights))
    return options[int(index)]


def _house(rng, centre, angle, gsd_m: float, frontage_px: float, depth_px: float) -> Building:
    main = rotated_rect(centre, frontage_px, depth_px, angle)
    parts = [main]
    if rng.random() < 0.35:
        # An L: a wing at one end of the back side.
        u = np.array([math.cos(angle), math.sin(angle)])
        v = np.array([-u[1], u[0]])
        wing_len, wing_dep = frontage_px * rng.uniform(0.35, 0.55), depth_px * rng.uniform(0.4, 0.7)
        end = rng.choice([-1, 1])
        wing_centre = (
            np.asarray(centre) + end * (frontage_px - wing_len) / 2 * u + (depth_px + wing_dep) / 2 * v
        )
        parts.append(rotated_rect(wing_centre, wing_len, wing_dep, angle))
    roof = "hip" if rng.random() < 0.4 else "gable"
    height = rng.uniform(*BUILDING_HEIGHT_M) / gsd_m
    return Building(tuple(parts), height, roof, vary_color(rng, _pick(rng, ROOF_COLORS), 0.1))


def vary_color(rng, color, spread: float) -> tuple[float, float, float]:
    """`color` (RGB) with each channel scaled by a random factor in 1 +- spread."""
    return tuple(
        float(c) for c in np.clip(np.asarray(color) * rng.uniform(1 - spread, 1 + spread, 3), 0, 255)
    )


def _car(rng, centre, angle, gsd_m: float) -> Vehicle:
    length = rng.uniform(*CAR_LENGTH_M) / gsd_m
    width = rng.uniform(*CAR_WIDTH_M) / gsd_m
    color = vary_color(rng, _pick(rng, CAR_COLORS, CAR_COLOR_WEIGHTS), 0.06)
    return Vehicle(rotated_rect(centre, length, width, angle), color)


@dataclass(frozen=True)
class _Lot:
    """A house lot beside a straight street piece: from `along_px` to `along_px + frontage_px`
    along the street, on `side` (+1 / -1) of it, the house set back `setback_px` from the kerb."""

    start: np.ndarray
    u: np.ndarray
    side: float
    kerb_px: float
    along_px: float
    frontage_px: float
    depth_px: float
    setback_px: float

    def point(self, along_px: float, out_px: float) -> np.ndarray:
        """The point `along_px` along the street and `out_px` beyond the kerb."""
        v = np.array([-self.u[1], self.u[0]])
        return self.start + along_px * self.u + self.side * (self.kerb_px + out_px) * v

    @property
    def street_angle(self) -> float:
        return math.atan2(self.u[1], self.u[0])

    @property
    def facing_angle(self) -> float:
        """Direction from the street to the lot."""
        return self.street_angle + self.side * math.pi / 2


def add_houses(rng, layout: Layout, occ: Occupancy, gsd_m: float, density: float, pool_rate: float) -> None:
    """Houses on lots along both sides of every street, with driveways, parked cars and pools."""
    for road in list(layout.roads):
        for start, u, length, _ in segments(road):
            for side in (-1.0, 1.0):
                along = rng.uniform(0, 8 / gsd_m)
                while along < length:
                    lot = _Lot(
                        start,
                        u,
                        side,
                        road.width_px / 2,
                        along,
                        rng.uniform(*HOUSE_SIZE_M) / gsd_m,
                        rng.uniform(0.7, 1.0) * rng.uniform(*HOUSE_SIZE_M) / gsd_m,
                        rng.uniform(*HOUSE_SETBACK_M) / gsd_m,
                    )
                    if rng.random() < density:
                        _build_on(rng, layout, occ, gsd_m, lot, pool_rate)
                    along += lot.frontage_px + rng.uniform(*LOT_GAP_M) / gsd_m


def _build_on(rng, layout: Layout, occ: Occupancy, gsd_m: float, lot: _Lot, pool_rate: float) -> None:
    """A house on `lot` if the ground is free, its driveway (maybe with a car) and maybe a pool."""
    centre = lot.point(lot.along_px + lot.frontage_px / 2, lot.setback_px + lot.depth_px / 2)
    # The house's local frame has its back towards +v: turn it by 180 degrees on the left side.
    house_angle = lot.street_angle if lot.side > 0 else lot.street_angle + math.pi
    house = _house(rng, centre, house_angle, gsd_m, lot.frontage_px, lot.depth_px)
    if not all(occ.is_free(part, 1.5 / gsd_m) for part in house.parts):
        return
    layout.buildings.append(house)
    for part in house.parts:
        occ.take(part)
    drive_len = lot.setback_px + 1.0 / gsd_m
    drive_centre = lot.point(lot.along_px + lot.frontage_px * rng.choice([0.2, 0.8]), drive_len / 2)
    layout.driveways.append(rotated_rect(drive_centre, DRIVEWAY_WIDTH_M / gsd_m, drive_len, lot.street_angle))
    if rng.random() < 0.45:
        layout.vehicles.append(
            _car(rng, drive_centre + rng.normal(0, 0.3 / gsd_m, 2), lot.facing_angle, gsd_m)
        )
    if rng.random() < pool_rate:
        size = rng.uniform(*POOL_SIZE_M, 2) / gsd_m
        behind = lot.setback_px + lot.depth_px + rng.uniform(2.0, 5.0) / gsd_m + size[1] / 2
        pool_centre = lot.point(lot.along_px + rng.uniform(0.3, 0.7) * lot.frontage_px, behind)
        pool = rotated_rect(pool_centre, size[0], size[1], lot.street_angle)
        if occ.is_free(pool, POOL_COPING_M / gsd_m + 1):
            layout.pools.append(pool)
            occ.take(pool)
    if rng.random() < SHED_RATE:
        size = rng.uniform(*SHED_SIZE_M) / gsd_m
        behind = lot.setback_px + lot.depth_px + rng.uniform(3.0, 8.0) / gsd_m + size / 2
        shed_centre = lot.point(lot.along_px + rng.choice([0.15, 0.85]) * lot.frontage_px, behind)
        shed = rotated_rect(shed_centre, size, size * rng.uniform(0.6, 1.0), lot.street_angle)
        if occ.is_free(shed, 1.0 / gsd_m):
            color = vary_color(rng, _pick(rng, ROOF_COLORS + FLAT_ROOF_COLORS), 0.1)
            layout.buildings.append(Building((shed,), SHED_HEIGHT_M / gsd_m, "gable", color))
            occ.take(shed)


def add_commercial(rng, layout: Layout, occ: Occupancy, gsd_m: float, count: int,
                   within: tuple[float, float, float, float] | None = None) -> None:
    """Large flat-roofed buildings next to a parking lot with rows of parked cars; each tried at
    12 random centres in the scene, or in `within` (x0, y0, x1, y1 scene pixels) where given."""
    h, w = layout.hw
    for _ in range(count):
        for _attempt in range(12):
            angle = rng.uniform(0, np.pi)
            size = rng.uniform(*COMMERCIAL_SIZE_M, 2) / gsd_m
            if within is None:
                centre = rng.uniform(0.08, 0.92, 2) * (w, h)
            else:
                centre = rng.uniform(within[:2], within[2:])
            u = np.array([math.cos(angle), math.sin(angle)])
            v = np.array([-u[1], u[0]])
            stall_w, stall_l = PARKING_STALL_M[0] / gsd_m, PARKING_STALL_M[1] / gsd_m
            rows = int(rng.integers(1, 3))
            lot_depth = rows * (2 * stall_l + 6.5 / gsd_m)
            lot_centre = centre + (size[1] / 2 + 2 / gsd_m + lot_depth / 2) * v
            building = rotated_rect(centre, size[0], size[1], angle)
            lot = rotated_rect(lot_centre, size[0], lot_depth, angle)
            if occ.is_free(building, 3 / gsd_m) and occ.is_free(lot, 1 / gsd_m):
                color = vary_color(rng, _pick(rng, FLAT_ROOF_COLORS), 0.06)
                layout.buildings.append(Building((building,), rng.uniform(6, 12) / gsd_m, "flat", color))
                layout.lots.append(lot)
                occ.take(building)
                occ.take(lot)
                _park_rows(rng, layout, gsd_m, lot_centre, u, v, size[0], lot_depth, rows, stall_w, stall_l)
                break


def _park_rows(rng, layout, gsd_m, lot_centre, u, v, lot_len, lot_depth, rows, stall_w, stall_l):
    fill = rng.uniform(0.25, 0.85)
    n_stalls = int(lot_len // stall_w) - 1
    row_pitch = lot_depth / rows
    for r in range(rows):
        row_centre = lot_centre + (-lot_depth / 2 + (r + 0.5) * row_pitch) * v
        for facing in (-1.0, 1.0):
            stall_row = row_centre + facing * (row_pitch / 2 - stall_l / 2 - 0.3 / gsd_m) * v
            for k in range(n_stalls):
                stall_centre = stall_row + (-lot_len / 2 + (k + 1) * stall_w) * u
                layout.stall_lines.append(
                    np.stack(
                        [
                            stall_centre - stall_w / 2 * u - stall_l / 2 * v,
                            stall_centre - stall_w / 2 * u + stall_l / 2 * v,
                        ]
                    )
                )
                if rng.random() < fill:
                    jitter = rng.normal(0, 0.15 / gsd_m, 2)
                    layout.vehicles.append(
                        _car(
                            rng,
                            stall_centre + jitter,
                            math.atan2(facing * v[1], facing * v[0]) + rng.normal(0, 0.04),
                            gsd_m,
                        )
                    )


def add_traffic(rng, layout: Layout, gsd_m: float, traffic: float, roads: list[Road] | None = None) -> None:
    """Cars driving on the right-hand lane of every road (or of `roads`), `traffic` (1: a busy
    scene's `TRAFFIC_PER_M`)."""
    centres = [v.corners.mean(0) for v in layout.vehicles]
    for road in layout.roads if roads is None else roads:
        for p0, u, length, angle in segments(road):
            v = np.array([-u[1], u[0]])
            n = rng.poisson(traffic * TRAFFIC_PER_M * length * gsd_m)
            for s in rng.uniform(0, length, n):
                lane = rng.choice([-1.0, 1.0])
                centre = p0 + s * u + lane * road.width_px * rng.uniform(0.2, 0.3) * v
                min_gap = CAR_LENGTH_M[1] * 1.3 / gsd_m
                if centres and np.min(np.hypot(*(np.asarray(centres) - centre).T)) < min_gap:
                    continue
                heading = angle if lane > 0 else angle + math.pi
                layout.vehicles.append(_car(rng, centre, heading + rng.normal(0, 0.03), gsd_m))
                centres.append(centre)


def _crown(rng, xy, gsd_m: float, greens) -> Crown:
    radius = rng.uniform(*CROWN_RADIUS_M) / gsd_m
    return Crown(
        float(xy[0]),
        float(xy[1]),
        radius,
        rng.uniform(*TREE_HEIGHT_M) / gsd_m,
        vary_color(rng, _pick(rng, greens), 0.12),
    )


def add_trees(
    rng,
    layout: Layout,
    occ: Occupancy,
    gsd_m: float,
    forest: np.ndarray,
    greens,
    yard_rate: float,
    scatter: int,
) -> None:
    """Forest stands where `forest` `(H/s, W/s)` is set, yard trees near houses, scattered trees.

    Crowns may overhang roads and lots but never stand on buildings or water.
    """
    h, w = layout.hw
    fs = h / forest.shape[0]
    spacing = 2.0 * np.mean(CROWN_RADIUS_M) / gsd_m * 0.8
    gy, gx = np.mgrid[0:h:spacing, 0:w:spacing]
    pts = np.stack([gx.ravel(), gy.ravel()], 1) + rng.uniform(-0.45, 0.45, (gx.size, 2)) * spacing
    pts = pts[(pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)]
    in_forest = forest[(pts[:, 1] / fs).astype(int), (pts[:, 0] / fs).astype(int)] > 0
    candidates = [pts[in_forest & occ.free_at(pts)]]
    for b in layout.buildings:
        if b.roof != "flat" and rng.random() < yard_rate:
            n = int(rng.integers(1, 4))
            centre = b.parts[0].mean(0)
            reach = np.hypot(*(b.parts[0][0] - b.parts[0][2])) * 0.5 + 4 / gsd_m
            ang = rng.uniform(0, 2 * np.pi, n)
            candidates.append(
                centre + np.stack([np.cos(ang), np.sin(ang)], 1) * reach * rng.uniform(1.0, 1.6, (n, 1))
            )
    scattered = rng.uniform(0, 1, (scatter, 2)) * (w, h)
    candidates.append(scattered)
    pts = np.concatenate(candidates)
    pts = pts[occ.free_at(pts)]
    for xy in pts:
        layout.crowns.append(_crown(rng, xy, gsd_m, greens))
