"""Scenes made of districts: dense built-up quarters beside open fields, forest and water.

The suburban generator (`scenes.build_layout`) spreads one density over the whole scene, so every
cell of the leader's grid holds the same mix of classes and gains about the same from a
follower's detail. Real aerial scenes are made of districts: in FloodNet's Harvey imagery,
streets of houses with pools and parked cars (some flooded) border pasture, woods and open
water; SDD's campus views alternate built quarters, lawns and car parks. This module partitions
a scene into a few districts of distinct kind and builds each with the suburban generator's
parts, restricted to it:

- `residential`: a dense street grid of houses (a third of the lots given a pool where it fits), parked and driving cars;
- `commercial`: flat-roofed buildings with full car parks, served by the main roads;
- `flooded`: a residential district under flood water (flooded buildings and roads);
- `fields`: farm fields on open ground; `forest`: closed tree cover; `water`: a lake.

Small objects (cars 3.8-5.4 m, pools 4-12 m: 13-18 px and 13-40 px at 0.3 m/px) lie almost only
in the built districts, where the leader's 4x coarser view loses them and a follower's keeps
them, so the cells worth refining are few and known. Main roads cross every district but the
lakes, at whose shores they stop.
"""

from __future__ import annotations

import cv2
import numpy as np

from skyseg_edge.data import layout as lay
from skyseg_edge.data.noise import fractal_noise

DISTRICT_KINDS = ("residential", "commercial", "flooded", "fields", "forest", "water")
#: How often each kind is drawn for a district (in `DISTRICT_KINDS` order).
DISTRICT_WEIGHTS = (0.15, 0.07, 0.08, 0.30, 0.25, 0.15)
BUILT_KINDS = ("residential", "commercial", "flooded")
OPEN_KINDS = ("fields", "forest", "water")
#: Districts per scene (inclusive): a 720 m x 480 m scene holds districts of about 220-290 m a side.
DISTRICTS_PER_SCENE = (3, 6)
#: Boundary wobble: the Voronoi distances are warped by noise of this amplitude (share of the
#: scene's diagonal), so districts are not straight-edged polygons.
BOUNDARY_WOBBLE = 0.08
#: Per built district: house density and pool rate; cars per metre of street, relative to
#: `layout.TRAFFIC_PER_M`; commercial buildings tried per hectare (each is placed at a random
#: spot of the scene, 12 tries, and kept where it falls whole on free commercial ground).
RESIDENTIAL_DENSITY = 0.95
RESIDENTIAL_POOL_RATE = 0.5
BUILT_TRAFFIC = 3.0
COMMERCIAL_PER_HA = 4.0
#: Fields per hectare of fields district (each 50-160 m a side; placement may fail on crowded ground).
FIELDS_PER_HA = 0.6


def district_map(rng: np.random.Generator, mask_hw: tuple[int, int]) -> np.ndarray:
    """District kind indices (into `DISTRICT_KINDS`) on a `mask_hw` grid: a warped Voronoi
    partition of `DISTRICTS_PER_SCENE` (3-6) districts, at least one built and one open."""
    h, w = mask_hw
    count = int(rng.integers(DISTRICTS_PER_SCENE[0], DISTRICTS_PER_SCENE[1] + 1))
    seeds = rng.uniform(0, 1, (count, 2)) * (w, h)
    kinds = rng.choice(len(DISTRICT_KINDS), size=count, p=np.asarray(DISTRICT_WEIGHTS) / sum(DISTRICT_WEIGHTS))
    built = [DISTRICT_KINDS.index(k) for k in BUILT_KINDS]
    open_ = [DISTRICT_KINDS.index(k) for k in OPEN_KINDS]
    if not np.isin(kinds, built).any():
        kinds[0] = rng.choice(built)
    if not np.isin(kinds, open_).any():
        kinds[-1] = rng.choice(open_)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    diagonal = float(np.hypot(h, w))
    warp = fractal_noise(rng, (h, w), (diagonal / 3, diagonal / 8), (1.0, 0.5), work_scale=4)
    distances = np.stack([np.hypot(xx - sx, yy - sy) for sx, sy in seeds])
    distances += BOUNDARY_WOBBLE * diagonal * warp[None] * np.linspace(-1.0, 1.0, count)[:, None, None]
    return kinds[np.argmin(distances, axis=0)].astype(np.uint8)


def _taken(mask: np.ndarray) -> lay.Occupancy:
    """An occupancy whose grid is `mask` (nonzero: taken)."""
    occupancy = lay.Occupancy((1, 1))
    occupancy.mask = mask.astype(np.uint8)
    return occupancy


def _restricted(occupancy: lay.Occupancy, allowed: np.ndarray) -> lay.Occupancy:
    """A copy of `occupancy` with everything outside `allowed` (its grid) taken."""
    return _taken(occupancy.mask | ~allowed)


def _merge(occupancy: lay.Occupancy, restricted: lay.Occupancy, allowed: np.ndarray) -> None:
    occupancy.mask |= restricted.mask & allowed.astype(np.uint8)


def _clip_roads(roads: list[lay.Road], allowed: np.ndarray, step_px: float) -> list[lay.Road]:
    """The parts of straight roads whose axis lies in `allowed` (the occupancy grid), as roads."""
    clipped = []
    outside = _taken(~allowed)
    for road in roads:
        p0, p1 = road.points[0], road.points[-1]
        n = max(2, int(np.hypot(*(p1 - p0)) / step_px))
        points = p0 + np.linspace(0.0, 1.0, n)[:, None] * (p1 - p0)
        keep = outside.free_at(points)
        start = None
        for i in range(n + 1):
            if i < n and keep[i]:
                start = i if start is None else start
            elif start is not None:
                if i - start >= 2:
                    clipped.append(lay.Road(np.stack([points[start], points[i - 1]]), road.width_px, road.main))
                start = None
    return clipped


def _lakes(mask: np.ndarray) -> list[np.ndarray]:
    """Scene-pixel polygons of the water districts (mask on the occupancy grid)."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [contour[:, 0].astype(float) * lay.OCCUPANCY_SCALE for contour in contours if len(contour) >= 3]


def build_district_layout(rng: np.random.Generator, hw: tuple[int, int], gsd_m: float,
                          greens) -> tuple[lay.Layout, np.ndarray]:
    """All objects of a district scene and its district map (on the occupancy grid, kinds as
    indices into `DISTRICT_KINDS`)."""
    layout, occupancy = lay.Layout(hw), lay.Occupancy(hw)
    districts = district_map(rng, occupancy.mask.shape)
    kind = {name: districts == DISTRICT_KINDS.index(name) for name in DISTRICT_KINDS}
    hectares = {name: mask.sum() * (lay.OCCUPANCY_SCALE * gsd_m) ** 2 / 1e4 for name, mask in kind.items()}

    layout.ponds.extend(_lakes(kind["water"]))
    for lake in layout.ponds:
        occupancy.take(cv2.convexHull(lake.astype(np.float32))[:, 0].astype(float))
    occupancy.mask |= kind["water"].astype(np.uint8)
    mains = [lay.Road(lay.crossing_line(rng, hw, 0.05 * max(hw)), rng.uniform(*lay.MAIN_ROAD_WIDTH_M) / gsd_m, True)
             for _ in range(int(rng.integers(1, 3)))]
    layout.roads.extend(_clip_roads(mains, ~kind["water"], 2.0 / gsd_m))  # they stop at a lake's shore
    homes = kind["residential"] | kind["flooded"]
    streets = lay.street_grid(rng, hw, gsd_m, 1.0)
    layout.roads.extend(_clip_roads(streets, homes, 2.0 / gsd_m))
    for road in layout.roads:
        occupancy.take_line(road)
    lay.add_sidewalks(rng, layout, gsd_m)

    commercial = _restricted(occupancy, kind["commercial"])
    lay.add_commercial(rng, layout, commercial, gsd_m, int(rng.poisson(COMMERCIAL_PER_HA * hectares["commercial"])))
    _merge(occupancy, commercial, kind["commercial"])
    houses = _restricted(occupancy, homes)
    lay.add_houses(rng, layout, houses, gsd_m, RESIDENTIAL_DENSITY, RESIDENTIAL_POOL_RATE)
    _merge(occupancy, houses, homes)
    fields = _restricted(occupancy, kind["fields"])
    lay.add_fields(rng, layout, fields, gsd_m, int(round(FIELDS_PER_HA * hectares["fields"])))
    _merge(occupancy, fields, kind["fields"])
    lay.add_traffic(rng, layout, gsd_m, BUILT_TRAFFIC)

    forest = cv2.resize(kind["forest"].astype(np.uint8), (max(2, hw[1] // 8), max(2, hw[0] // 8)),
                        interpolation=cv2.INTER_NEAREST)
    lay.add_trees(rng, layout, occupancy, gsd_m, forest, greens, yard_rate=0.8, scatter=int(rng.integers(5, 25)))
    return layout, districts


def flooded_depth(districts: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Flood depth `(H, W)` float32 in 0..1: the flooded districts under water, feathered at
    their edges (a Gaussian of 8 px, 2.4 m at 0.3 m/px)."""
    flooded = (districts == DISTRICT_KINDS.index("flooded")).astype(np.float32)
    depth = cv2.resize(flooded, (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR)
    return np.clip(cv2.GaussianBlur(depth, (0, 0), 8.0), 0.0, 1.0).astype(np.float32)
