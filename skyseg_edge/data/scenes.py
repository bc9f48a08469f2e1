"""Procedural high-resolution aerial scenes with FloodNet-class labels.

`generate_scene(seed, index)` is a pure function of its arguments: every process that calls it gets
the same image and labels, so scenes never need to be shipped. A scene is a nadir view of a
suburban or rural place around Houston, some of it under flood water: textured ground, farm
fields, a river and ponds, roads and a street grid, houses with gable or hip roofs, commercial
buildings with parking lots, pools, trees and cars, with the shadows of all of them.
`world="districts"` builds the scene from districts of distinct kind instead (`data.districts`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from skyseg_edge.data import layout as lay
from skyseg_edge.data import painting as paint
from skyseg_edge.data.classes import FLOODNET_CLASSES
from skyseg_edge.data.districts import build_district_layout, flooded_depth
from skyseg_edge.data.geo import GeoReference
from skyseg_edge.data.noise import fractal_noise

#: Scene size (height, width) in pixels.
DEFAULT_SCENE_HW = (1600, 2400)
#: Ground sample distance (m / px): a 3.8-5.4 m car spans 13-18 px, so 3-5 px in the leader's
#: 4x coarser view; the default scene covers 720 m x 480 m.
SCENE_GSD_M = 0.3
#: Scenes lie around Houston, Texas (where FloodNet's Hurricane Harvey imagery was taken).
ORIGIN_LAT_DEG = (29.5, 30.1)
ORIGIN_LON_DEG = (-95.8, -95.0)

#: Permanent water: murky green, silty brown, blue-grey (RGB albedo).
RIVER_COLORS = ((62, 90, 60), (118, 100, 70), (52, 80, 100))
#: Bare ground: red-brown earth, sand, grey gravel.
SOIL_COLORS = ((162, 112, 84), (184, 164, 128), (146, 140, 128))
#: Flood water: muddy brown, dark silt, olive-brown.
FLOOD_COLORS = ((146, 116, 78), (104, 92, 66), (122, 112, 76))
#: Tree greens: broadleaf, pine, light broadleaf.
TREE_GREENS = ((52, 82, 40), (40, 70, 44), (70, 92, 46))

#: Share of scenes with flood water, and the share of the scene it covers when there is some.
FLOODED_SCENE_RATE = 0.8
FLOOD_SHARE = (0.1, 0.4)
#: Flood depth (in terrain standard deviations) at which the water is fully opaque.
FLOOD_DEPTH_RAMP = 0.25
#: How much lower the terrain is next to a river (in terrain standard deviations), and over
#: what distance (m) the valley rises.
RIVER_VALLEY_DEPTH = 2.0
RIVER_VALLEY_M = 60.0


@dataclass(frozen=True)
class Scene:
    """A full-resolution nadir scene: image `(H, W, 3)` uint8 RGB, labels `(H, W)` uint8."""

    image: np.ndarray
    labels: np.ndarray
    class_names: tuple[str, ...]
    geo: GeoReference
    name: str

    @property
    def hw(self) -> tuple[int, int]:
        return (int(self.labels.shape[0]), int(self.labels.shape[1]))


@dataclass(frozen=True)
class SceneStyle:
    """What kind of place a scene shows; shares and rates are fractions (0..1)."""

    density: float
    commercial: int
    main_roads: int
    river: bool
    ponds: int
    flood_share: float
    soil_share: float
    forest_share: float
    traffic: float
    pool_rate: float
    sidewalks: bool


def sample_style(rng: np.random.Generator) -> SceneStyle:
    """How built-up (Beta(2, 1.6), mean 0.56), flooded (80% of scenes), wooded, busy a scene is."""
    density = float(rng.beta(2.0, 1.6))
    flooded = rng.random() < FLOODED_SCENE_RATE
    return SceneStyle(
        density=density,
        commercial=int(rng.poisson(1.2 * density)),
        main_roads=int(rng.integers(1, 3)),
        river=bool(rng.random() < 0.55),
        ponds=int(rng.integers(0, 3)),
        flood_share=float(rng.uniform(*FLOOD_SHARE)) if flooded else 0.0,
        soil_share=float(rng.uniform(0.04, 0.18)),
        forest_share=float(rng.uniform(0.06, 0.3) * (1.3 - density)),
        traffic=float(rng.uniform(0.3, 1.0)),
        pool_rate=float(rng.uniform(0.1, 0.4)),
        sidewalks=bool(rng.random() < 0.6),
    )


def _one_of(rng, options):
    return options[int(rng.integers(len(options)))]


def sample_palette(rng: np.random.Generator) -> paint.Palette:
    """Colours and light of one scene; the ranges keep each class recognisable."""
    grey = rng.uniform(85, 120)
    return paint.Palette(
        grass_lush=lay.vary_color(rng, (72, 112, 48), 0.12),
        grass_dry=lay.vary_color(rng, (124, 134, 66), 0.1),
        soil=lay.vary_color(rng, _one_of(rng, SOIL_COLORS), 0.08),
        concrete=lay.vary_color(rng, (182, 180, 172), 0.07),
        asphalt=lay.vary_color(rng, (grey, grey, grey), 0.04),
        river=lay.vary_color(rng, _one_of(rng, RIVER_COLORS), 0.1),
        flood=lay.vary_color(rng, _one_of(rng, FLOOD_COLORS), 0.08),
        pool=lay.vary_color(rng, (56, 176, 206), 0.1),
        sun_azimuth_rad=float(rng.uniform(0, 2 * math.pi)),
        shadow_length=float(1.0 / math.tan(math.radians(rng.uniform(35, 70)))),
        shadow_strength=float(rng.uniform(0.3, 0.55)),
        white_balance=tuple(float(g) for g in rng.uniform(0.92, 1.08, 3)),
        haze=float(rng.uniform(0.0, 0.12)),
        grain=float(rng.uniform(1.5, 4.0)),
    )


def _top_share(field: np.ndarray, share: float) -> np.ndarray:
    """`field > threshold` with the threshold set so that about `share` of the pixels pass."""
    if share <= 0:
        return np.zeros(field.shape, bool)
    return field > np.quantile(field[::8, ::8], 1.0 - share)


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of scene `index` in family `seed` (independent streams for every pair)."""
    if seed < 0 or index < 0:
        raise ValueError(f"seed and index must be non-negative, got seed={seed}, index={index}")
    return np.random.default_rng(np.random.SeedSequence([seed, index]))


def build_layout(
    rng: np.random.Generator, hw: tuple[int, int], style: SceneStyle, gsd_m: float
) -> lay.Layout:
    """All objects of a scene, placed so that they do not overlap (crowns may overhang)."""
    layout = lay.Layout(hw)
    occupancy = lay.Occupancy(hw)
    area_scale = hw[0] * hw[1] / (DEFAULT_SCENE_HW[0] * DEFAULT_SCENE_HW[1])
    lay.add_water(rng, layout, occupancy, gsd_m, style.river, style.ponds)
    lay.add_roads(rng, layout, occupancy, gsd_m, style.main_roads, 0.9 * style.density, style.sidewalks)
    lay.add_commercial(rng, layout, occupancy, gsd_m, style.commercial)
    lay.add_fields(rng, layout, occupancy, gsd_m, int(rng.poisson(5 * (1 - style.density) ** 2 * area_scale)))
    lay.add_houses(rng, layout, occupancy, gsd_m, style.density, style.pool_rate)
    lay.add_traffic(rng, layout, gsd_m, style.traffic)
    forest_hw = (max(2, hw[0] // 8), max(2, hw[1] // 8))
    forest = _top_share(
        fractal_noise(rng, forest_hw, (7.5 / gsd_m, 3 / gsd_m), (1.0, 0.5), work_scale=1), style.forest_share
    )
    greens = [lay.vary_color(rng, g, 0.15) for g in TREE_GREENS]
    scatter = int(rng.integers(10, 60) * area_scale)
    lay.add_trees(rng, layout, occupancy, gsd_m, forest, greens, yard_rate=0.8, scatter=scatter)
    return layout


def flood_depth(rng: np.random.Generator, layout: lay.Layout, style: SceneStyle, gsd_m: float) -> np.ndarray:
    """Flood depth `(H, W)` float32 in 0..1 (0 = dry): the lowest `flood_share` of a terrain
    that falls towards the rivers."""
    hw = layout.hw
    terrain = fractal_noise(rng, hw, (150 / gsd_m, 60 / gsd_m, 20 / gsd_m), (1.0, 0.45, 0.2), work_scale=8)
    if style.flood_share <= 0:
        return np.zeros(hw, np.float32)
    if layout.rivers:
        dry = np.ones(hw, np.uint8)
        for river in layout.rivers:
            cv2.polylines(dry, [np.round(river.points).astype(np.int32)], False, 0, int(river.width_px))
        distance_px = cv2.distanceTransform(dry, cv2.DIST_L2, 3)
        terrain -= RIVER_VALLEY_DEPTH * np.exp(-distance_px * (gsd_m / RIVER_VALLEY_M))
    level = np.quantile(terrain[::8, ::8], style.flood_share)
    return np.clip((level - terrain) / FLOOD_DEPTH_RAMP, 0.0, 1.0).astype(np.float32)


#: The scene families (`generate_scene(world=...)`): `suburban`, one density over the whole
#: scene (the shipped checkpoints' world), and `districts` (`data.districts`).
WORLDS = ("suburban", "districts")


def generate_scene(seed: int, index: int, size_hw: tuple[int, int] = DEFAULT_SCENE_HW, *,
                   world: str = "suburban") -> Scene:
    """Scene `index` of family `seed` in `world` (`WORLDS`): `size_hw` pixels at `SCENE_GSD_M`
    metres per pixel."""
    if world not in WORLDS:
        raise ValueError(f"unknown world {world!r}; valid: {', '.join(WORLDS)}")
    rng = scene_rng(seed, index)
    hw = (int(size_hw[0]), int(size_hw[1]))
    if min(hw) < 64:
        raise ValueError(f"size_hw must be at least 64x64, got {hw}")
    gsd = SCENE_GSD_M
    if world == "suburban":
        style = sample_style(rng)
        soil_share = style.soil_share
    else:
        soil_share = float(rng.uniform(0.04, 0.18))
    palette = sample_palette(rng)
    geo = GeoReference(float(rng.uniform(*ORIGIN_LAT_DEG)), float(rng.uniform(*ORIGIN_LON_DEG)), gsd)
    if world == "suburban":
        layout = build_layout(rng, hw, style, gsd)
        depth = flood_depth(rng, layout, style, gsd)
    else:
        greens = [lay.vary_color(rng, g, 0.15) for g in TREE_GREENS]
        layout, districts = build_district_layout(rng, hw, gsd, greens)
        depth = flooded_depth(districts, hw)
    flooded = depth > 0
    fields = paint.make_fields(rng, hw, gsd)
    soil = _top_share(
        fields.patches * 0.3 + fractal_noise(rng, hw, (30 / gsd, 12 / gsd), (1.0, 0.5), work_scale=8),
        soil_share,
    )

    canvas = paint.Canvas(hw)
    paint.paint_ground(canvas, palette, fields, soil)
    paint.paint_fields(canvas, layout, palette)
    paint.paint_roads(canvas, layout, palette, gsd)
    paint.paint_water(canvas, layout, palette)
    paint.paint_pools(canvas, layout, palette, lay.POOL_COPING_M / gsd)
    paint.paint_buildings(canvas, layout, palette, flooded, gsd)
    paint.paint_vehicles(canvas, layout, palette, gsd)
    paint.paint_crowns(canvas, layout, palette)
    image = paint.textured(canvas, fields)
    image = paint.flood(image, canvas, palette, fields, depth)
    image = paint.shaded(image, canvas, palette)
    paint.flood_labels(canvas.labels, flooded)
    image = paint.camera_response(image, palette, fields)
    family = "synthetic" if world == "suburban" else world
    return Scene(image, canvas.labels, FLOODNET_CLASSES, geo, f"{family}-s{seed}-{index:07d}")
