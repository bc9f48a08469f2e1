"""Scenes made of districts: one built-up town beside open fields, forest and water.

The suburban generator (`scenes.build_layout`) spreads one density over the whole scene, so every
cell of the leader's grid holds the same mix of classes and gains about the same from a
follower's detail. Real aerial scenes are made of districts: in FloodNet's Harvey imagery,
streets of houses with pools and parked cars (some flooded) border pasture, woods and open
water; SDD's campus views alternate built quarters, lawns and car parks. This module lays one or
two open districts over a scene and one town inside them, and builds each with the suburban
generator's parts, restricted to it:

- `residential`: a dense street grid of houses (half of the lots given a pool where it fits), parked and driving cars;
- `commercial`: flat-roofed buildings with full car parks;
- `flooded`: a residential town under flood water (flooded buildings and roads);
- `fields`: farm fields on open ground; `forest`: closed tree cover; `water`: a lake.

Small objects (cars 3.8-5.4 m, pools 4-12 m: 13-18 px and 13-40 px at 0.3 m/px) lie almost only
in the town, about 200 m x 150 m, where the leader's 4x coarser view loses them and a follower's
keeps them, so the cells worth refining are few and known. Main roads cross the scene but stop at
a lake's shore; outside the town they carry a tenth of its traffic.
"""

from __future__ import annotations

import cv2
import numpy as np

from skyseg_edge.data import layout as lay
from skyseg_edge.data.noise import fractal_noise

DISTRICT_KINDS = ("residential", "commercial", "flooded", "fields", "forest", "water")
BUILT_KINDS = ("residential", "commercial", "flooded")
OPEN_KINDS = ("fields", "forest", "water")
#: Open districts per scene (inclusive), which share the scene outside the town, and how often
#: each open kind is drawn (in `OPEN_KINDS` order); at least one is land (fields or forest).
OPEN_DISTRICTS_PER_SCENE = (1, 2)
OPEN_WEIGHTS = (0.40, 0.20, 0.15)
#: Boundary wobble between the open districts: their Voronoi distances are warped by noise of
#: this amplitude (share of the scene's diagonal), so districts are not straight-edged polygons.
BOUNDARY_WOBBLE = 0.08
#: The one town of a scene: its kind (in `BUILT_KINDS` order, drawn with these weights), a box
#: of these half extents (shares of the scene's width and height: about 200 m x 150 m in a
#: 720 m x 480 m scene, 9% of it) whose edge is warped by noise of `TOWN_EDGE_WOBBLE` of the half
#: extents, centred on land in the middle `TOWN_CENTRE` span of each axis.
TOWN_WEIGHTS = (0.5, 0.25, 0.25)
TOWN_HALF_EXTENT = (0.14, 0.16)
TOWN_EDGE_WOBBLE = 0.15
TOWN_CENTRE = (0.2, 0.8)
#: Per built district: house density and pool rate; cars per metre of street, relative to
#: `layout.TRAFFIC_PER_M`, in the town and (as a share of it) on the main roads outside it;
#: commercial buildings tried per hectare (each at a random spot of the town's bounding box,
#: 12 tries, kept where it falls whole on free commercial ground).
RESIDENTIAL_DENSITY = 0.95
RESIDENTIAL_POOL_RATE = 0.5
BUILT_TRAFFIC = 3.0
RURAL_TRAFFIC_SHARE = 0.1
COMMERCIAL_PER_HA = 4.0
#: Fields per hectare of fields district (each 50-160 m a side; placement may fail on crowded ground).
FIELDS_PER_HA = 0.6


def _open_map(rng: np.random.Generator, mask_hw: tuple[int, int], warp: np.ndarray) -> np.ndarray:
    """Open kind indices (into `DISTRICT_KINDS`): a warped Voronoi partition of
    `OPEN_DISTRICTS_PER_SCENE` districts, at least one of them land."""
    h, w = mask_hw
    count = int(rng.integers(OPEN_DISTRICTS_PER_SCENE[0], OPEN_DISTRICTS_PER_SCENE[1] + 1))
    seeds = rng.uniform(0, 1, (count, 2)) * (w, h)
    kinds = rng.choice(len(OPEN_KINDS), size=count, p=np.asarray(OPEN_WEIGHTS) / sum(OPEN_WEIGHTS))
    water = OPEN_KINDS.index("water")
    if (kinds == water).all():
        land = np.asarray(OPEN_WEIGHTS[:water])
        kinds[0] = rng.choice(water, p=land / land.sum())
    kinds = np.asarray([DISTRICT_KINDS.index(OPEN_KINDS[k]) for k in kinds])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    distances = np.stack([np.hypot(xx - sx, yy - sy) for sx, sy in seeds])
    distances += BOUNDARY_WOBBLE * float(np.hypot(h, w)) * warp[None] * np.linspace(-1.0, 1.0, count)[:, None, None]
    return kinds[np.argmin(distances, axis=0)].astype(np.uint8)


def _town_mask(rng: np.random.Generator, open_map: np.ndarray, warp: np.ndarray) -> np.ndarray:
    """The town on the grid of `open_map`: a box of `TOWN_HALF_EXTENT` with a warped edge,
    centred on a land pixel of the `TOWN_CENTRE` span (the last of 32 tries where all were water)."""
    h, w = open_map.shape
    water = DISTRICT_KINDS.index("water")
    for _ in range(32):
        cx, cy = rng.uniform(*TOWN_CENTRE, 2) * (w, h)
        if open_map[int(cy), int(cx)] != water:
            break
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    box = np.maximum(np.abs(xx - cx) / (TOWN_HALF_EXTENT[0] * w), np.abs(yy - cy) / (TOWN_HALF_EXTENT[1] * h))
    return box + TOWN_EDGE_WOBBLE * warp <= 1.0


def district_map(rng: np.random.Generator, mask_hw: tuple[int, int]) -> np.ndarray:
    """District kind indices (into `DISTRICT_KINDS`) on a `mask_hw` grid: one or two open
    districts (`_open_map`) and one town of a built kind inside them (`_town_mask`)."""
    h, w = mask_hw
    diagonal = float(np.hypot(h, w))
    warp = fractal_noise(rng, (h, w), (diagonal / 3, diagonal / 8), (1.0, 0.5), work_scale=4)
    districts = _open_map(rng, mask_hw, warp)
    town = DISTRICT_KINDS.index(BUILT_KINDS[int(rng.choice(len(BUILT_KINDS), p=TOWN_WEIGHTS))])
    edge = fractal_noise(rng, (h, w), (diagonal / 6, diagonal / 16), (1.0, 0.5), work_scale=4)
    districts[_town_mask(rng, districts, edge)] = town
    return districts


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


def _bounds(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """The scene-pixel box (x0, y0, x1, y1) around `mask` (the occupancy grid), or None if empty."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return None
    return (xs.min() * lay.OCCUPANCY_SCALE, ys.min() * lay.OCCUPANCY_SCALE,
            (xs.max() + 1) * lay.OCCUPANCY_SCALE, (ys.max() + 1) * lay.OCCUPANCY_SCALE)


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
    occupancy.mask |= kind["water"].astype(np.uint8)  # the lakes themselves, not their hulls (a shore town)
    mains = [lay.Road(lay.crossing_line(rng, hw, 0.05 * max(hw)), rng.uniform(*lay.MAIN_ROAD_WIDTH_M) / gsd_m, True)
             for _ in range(int(rng.integers(1, 3)))]
    mains = _clip_roads(mains, ~kind["water"], 2.0 / gsd_m)  # they stop at a lake's shore
    layout.roads.extend(mains)
    homes = kind["residential"] | kind["flooded"]
    town = homes | kind["commercial"]
    streets = _clip_roads(lay.street_grid(rng, hw, gsd_m, 1.0), homes, 2.0 / gsd_m)
    layout.roads.extend(streets)
    for road in layout.roads:
        occupancy.take_line(road)
    lay.add_sidewalks(rng, layout, gsd_m)

    commercial = _restricted(occupancy, kind["commercial"])
    lay.add_commercial(rng, layout, commercial, gsd_m, int(rng.poisson(COMMERCIAL_PER_HA * hectares["commercial"])),
                       within=_bounds(kind["commercial"]))
    _merge(occupancy, commercial, kind["commercial"])
    houses = _restricted(occupancy, homes)
    lay.add_houses(rng, layout, houses, gsd_m, RESIDENTIAL_DENSITY, RESIDENTIAL_POOL_RATE)
    _merge(occupancy, houses, homes)
    fields = _restricted(occupancy, kind["fields"])
    lay.add_fields(rng, layout, fields, gsd_m, int(round(FIELDS_PER_HA * hectares["fields"])))
    _merge(occupancy, fields, kind["fields"])
    lay.add_traffic(rng, layout, gsd_m, BUILT_TRAFFIC, streets + _clip_roads(mains, town, 2.0 / gsd_m))
    lay.add_traffic(rng, layout, gsd_m, BUILT_TRAFFIC * RURAL_TRAFFIC_SHARE, _clip_roads(mains, ~town, 2.0 / gsd_m))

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
