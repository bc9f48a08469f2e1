"""Turning a scene layout into an RGB image and a FloodNet-class label map.

Painting happens at full resolution on a `Canvas` of four layers of the same size:
- `albedo` `(H, W, 3)` float32: the colour of each surface before texture, flood and shadow;
- `material` `(H, W)` uint8: what the surface is made of (decides texture, flood and shadowing);
- `labels` `(H, W)` uint8: the FloodNet class;
- `shadow` `(H, W)` uint8: 255 where a building, car or tree casts its shadow.
Objects are drawn in painter's order (ground, fields, lots, roads, water, pools, roofs, cars,
crowns); texture, flood water, shadows and the camera's response are then applied to the whole
image at once, so the cost is a fixed number of full-image passes plus one cheap drawing call per
object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from skyseg_edge.data.classes import FLOODNET_CLASSES
from skyseg_edge.data.layout import Building, Layout, segments
from skyseg_edge.data.noise import fractal_noise, value_noise

BACKGROUND = FLOODNET_CLASSES.index("background")
BUILDING_FLOODED = FLOODNET_CLASSES.index("building-flooded")
BUILDING = FLOODNET_CLASSES.index("building-non-flooded")
ROAD_FLOODED = FLOODNET_CLASSES.index("road-flooded")
ROAD = FLOODNET_CLASSES.index("road-non-flooded")
WATER = FLOODNET_CLASSES.index("water")
TREE = FLOODNET_CLASSES.index("tree")
VEHICLE = FLOODNET_CLASSES.index("vehicle")
POOL = FLOODNET_CLASSES.index("pool")
GRASS = FLOODNET_CLASSES.index("grass")

M_GRASS, M_SOIL, M_CONCRETE, M_ASPHALT, M_MARKING, M_WATER, M_POOL, M_ROOF, M_CAR, M_TREE = range(10)

#: Texture contrast per material (multiplicative): metre-scale patchiness, pixel grain, foliage.
TEXTURE = np.array(
    [
        (0.10, 0.10, 0.00),  # grass
        (0.16, 0.12, 0.00),  # soil
        (0.05, 0.04, 0.00),  # concrete
        (0.06, 0.06, 0.00),  # asphalt
        (0.03, 0.03, 0.00),  # marking
        (0.03, 0.005, 0.00),  # water
        (0.03, 0.01, 0.00),  # pool
        (0.04, 0.04, 0.00),  # roof
        (0.00, 0.02, 0.00),  # car
        (0.04, 0.05, 0.28),  # tree
    ],
    dtype=np.float32,
)
#: Materials that receive cast shadows (roofs, cars and crowns are above the shadows they cast).
RECEIVES_SHADOW = np.array([1, 1, 1, 1, 1, 1, 1, 0, 0, 0], dtype=np.float32)
#: Opacity of deep flood water over each material: roads and their markings show through,
#: roofs get a further muddy wash where the water reaches them, crowns stand above the water.
FLOOD_OPACITY = np.array([0.97, 0.97, 0.97, 0.5, 0.45, 0.0, 0.0, 0.3, 0.45, 0.0], dtype=np.float32)
#: Flooded buildings are stained by the muddy water around them: this share of the roof colour
#: becomes flood colour (more where the water itself reaches the roof, see FLOOD_OPACITY).
FLOODED_ROOF_WASH = 0.35
#: Opacity at the water's edge relative to deep water.
FLOOD_EDGE_OPACITY = 0.7
#: A building is flooded when water covers this share of its footprint plus a ring around it.
FLOODED_BUILDING_SHARE = 0.3
FLOODED_RING_M = 3.0
#: Heights (m) used for the shadows of cars; crowns cast their shadow from 80% of tree height.
CAR_HEIGHT_M = 1.5
CROWN_SHADOW_HEIGHT = 0.8

CONCRETE_COPING = (205, 200, 190)
STALL_PAINT = (225, 225, 220)
CENTRE_LINE_PAINT = (215, 190, 80)
GLASS = (40, 45, 52)

#: Sub-pixel precision of drawing (fractional bits, cv2 drawing functions' `shift`).
SHIFT = 3


@dataclass(frozen=True)
class Palette:
    """Colours of one scene (RGB albedo, 0..255) and its light and camera."""

    grass_lush: tuple[float, float, float]
    grass_dry: tuple[float, float, float]
    soil: tuple[float, float, float]
    concrete: tuple[float, float, float]
    asphalt: tuple[float, float, float]
    river: tuple[float, float, float]
    flood: tuple[float, float, float]
    pool: tuple[float, float, float]
    sun_azimuth_rad: float
    shadow_length: float
    shadow_strength: float
    white_balance: tuple[float, float, float]
    haze: float
    grain: float

    @property
    def to_sun(self) -> np.ndarray:
        """Unit vector `(2,)` from an object towards the sun, in image coordinates."""
        return -np.array([math.cos(self.sun_azimuth_rad), math.sin(self.sun_azimuth_rad)])


@dataclass(frozen=True)
class Fields:
    """Random fields `(H, W)` float32 with zero mean and unit std, shared by all materials."""

    colour: np.ndarray
    patches: np.ndarray
    detail: np.ndarray
    foliage: np.ndarray
    grain: np.ndarray


def make_fields(rng: np.random.Generator, hw: tuple[int, int], gsd_m: float) -> Fields:
    """Colour variation over 40-90 m, patchiness over 3-8 m, 2.5 px detail, 0.6 m leaves, and
    per-pixel sensor grain."""
    return Fields(
        colour=fractal_noise(rng, hw, (90 / gsd_m, 40 / gsd_m), (1.0, 0.5), work_scale=8),
        patches=fractal_noise(rng, hw, (8 / gsd_m, 3 / gsd_m), (1.0, 0.6), work_scale=4),
        detail=value_noise(rng, hw, 2.5),
        foliage=value_noise(rng, hw, 0.6 / gsd_m),
        grain=rng.standard_normal(hw, dtype=np.float32),
    )


def _fixed(points) -> np.ndarray:
    """Points in cv2's fixed-point format for `shift=SHIFT`."""
    return np.round(np.asarray(points) * (1 << SHIFT)).astype(np.int32)


class Canvas:
    """The painting layers, and drawing operations that keep them consistent."""

    def __init__(self, hw: tuple[int, int]):
        self.albedo = np.zeros((*hw, 3), np.float32)
        self.material = np.zeros(hw, np.uint8)
        self.labels = np.zeros(hw, np.uint8)
        self.shadow = np.zeros(hw, np.uint8)

    def polygon(self, polygon, color, material: int, label: int) -> None:
        pts = [_fixed(polygon)]
        cv2.fillPoly(self.albedo, pts, tuple(map(float, color)), cv2.LINE_8, SHIFT)
        cv2.fillPoly(self.material, pts, material, cv2.LINE_8, SHIFT)
        cv2.fillPoly(self.labels, pts, label, cv2.LINE_8, SHIFT)

    def polyline(self, points, thickness_px: float, color, material: int, label: int) -> None:
        pts = [_fixed(points)]
        t = max(1, int(round(thickness_px)))
        cv2.polylines(self.albedo, pts, False, tuple(map(float, color)), t, cv2.LINE_8, SHIFT)
        cv2.polylines(self.material, pts, False, material, t, cv2.LINE_8, SHIFT)
        cv2.polylines(self.labels, pts, False, label, t, cv2.LINE_8, SHIFT)

    def disc(
        self, centre, radius_px: float, color, material: int | None = None, label: int | None = None
    ) -> None:
        """A filled disc; without `material` and `label` only the colour changes."""
        c, r = tuple(_fixed(centre).tolist()), int(_fixed(radius_px))
        cv2.circle(self.albedo, c, r, tuple(map(float, color)), -1, cv2.LINE_8, SHIFT)
        if material is not None:
            cv2.circle(self.material, c, r, material, -1, cv2.LINE_8, SHIFT)
        if label is not None:
            cv2.circle(self.labels, c, r, label, -1, cv2.LINE_8, SHIFT)

    def prism_shadow(self, polygon: np.ndarray, offset: np.ndarray) -> None:
        """Shadow of a prism standing on `polygon`: the hull of its base and its top moved by `offset`."""
        hull = cv2.convexHull(np.concatenate([polygon, polygon + offset]).astype(np.float32))[:, 0]
        cv2.fillConvexPoly(self.shadow, _fixed(hull), 255, cv2.LINE_8, SHIFT)

    def disc_shadow(self, centre, radius_px: float) -> None:
        cv2.circle(
            self.shadow, tuple(_fixed(centre).tolist()), int(_fixed(radius_px)), 255, -1, cv2.LINE_8, SHIFT
        )


def _blend(a, b, t: np.ndarray) -> np.ndarray:
    """`a + (b - a) * t` per pixel: colours a, b `(3,)` and weights t `(H, W)` -> `(H, W, 3)`."""
    a = np.asarray(a, np.float32)
    out = np.multiply(t[..., None], np.asarray(b, np.float32) - a)
    out += a
    return out


def paint_ground(canvas: Canvas, palette: Palette, fields: Fields, soil: np.ndarray) -> None:
    """Grass with lush and dry parts; bare ground (background) where `soil` `(H, W)` bool is set."""
    t = np.clip(0.5 + 0.35 * fields.colour, 0.0, 1.0)
    canvas.albedo[:] = _blend(palette.grass_lush, palette.grass_dry, t)
    canvas.labels[:] = GRASS
    canvas.material[:] = M_GRASS
    soil_t = np.clip(0.5 + 0.3 * fields.patches[soil], 0.0, 1.0)[:, None]
    soil_rgb = np.asarray(palette.soil, np.float32)
    canvas.albedo[soil] = soil_rgb * (1.0 - 0.2 * soil_t)
    canvas.labels[soil] = BACKGROUND
    canvas.material[soil] = M_SOIL


def paint_fields(canvas: Canvas, layout: Layout, palette: Palette) -> None:
    """Farm fields: rows of crop (grass) or furrows of bare soil (background)."""
    for f in layout.fields:
        if f.ploughed:
            base, material, label = np.asarray(palette.soil) * 0.85, M_SOIL, BACKGROUND
        else:
            base, material, label = np.asarray(palette.grass_lush) * 1.05, M_GRASS, GRASS
        canvas.polygon(f.corners, base, material, label)
        u = np.array([math.cos(f.angle_rad), math.sin(f.angle_rad)])
        v = np.array([-u[1], u[0]])
        centre = f.corners.mean(0)
        for t in np.arange(-f.width_px / 2 + f.row_px / 2, f.width_px / 2, f.row_px):
            row = np.stack([centre - f.length_px / 2 * u + t * v, centre + f.length_px / 2 * u + t * v])
            canvas.polyline(row, f.row_px * 0.45, base * 0.8, material, label)


def paint_roads(canvas: Canvas, layout: Layout, palette: Palette, gsd_m: float) -> None:
    """Parking lots, sidewalks and driveways (background), then roads with centre lines on main roads."""
    for lot in layout.lots:
        canvas.polygon(lot, palette.concrete, M_CONCRETE, BACKGROUND)
    for line in layout.stall_lines:
        canvas.polyline(line, 0.15 / gsd_m, STALL_PAINT, M_MARKING, BACKGROUND)
    for walk in layout.sidewalks:
        canvas.polyline(walk.points, walk.width_px, palette.concrete, M_CONCRETE, BACKGROUND)
    for drive in layout.driveways:
        canvas.polygon(drive, palette.concrete, M_CONCRETE, BACKGROUND)
    for road in sorted(layout.roads, key=lambda r: r.main):
        tone = 0.85 if road.main else 1.0
        canvas.polyline(road.points, road.width_px, np.asarray(palette.asphalt) * tone, M_ASPHALT, ROAD)
    for road in layout.roads:
        if road.main:
            _centre_dashes(canvas, road, gsd_m)


def _centre_dashes(canvas: Canvas, road, gsd_m: float) -> None:
    """3 m dashes every 9 m (US MUTCD broken centre line)."""
    dash_px, period_px = 3.0 / gsd_m, 9.0 / gsd_m
    for p0, u, length, _ in segments(road):
        for s in np.arange(0, length - dash_px, period_px):
            dash = np.stack([p0 + s * u, p0 + (s + dash_px) * u])
            canvas.polyline(dash, 0.2 / gsd_m, CENTRE_LINE_PAINT, M_MARKING, ROAD)


def paint_water(canvas: Canvas, layout: Layout, palette: Palette) -> None:
    for river in layout.rivers:
        canvas.polyline(river.points, river.width_px, palette.river, M_WATER, WATER)
    for pond in layout.ponds:
        canvas.polygon(pond, palette.river, M_WATER, WATER)


def paint_pools(canvas: Canvas, layout: Layout, palette: Palette, coping_px: float) -> None:
    """Pools with a concrete coping (background) and a lighter shallow end."""
    for pool in layout.pools:
        centre = pool.mean(0)
        half_diag = np.linalg.norm(pool[0] - centre)
        canvas.polygon(
            centre + (pool - centre) * (1 + 1.4 * coping_px / half_diag),
            CONCRETE_COPING,
            M_CONCRETE,
            BACKGROUND,
        )
        canvas.polygon(pool, palette.pool, M_POOL, POOL)
        mid = (pool + np.roll(pool, -1, axis=0)) / 2
        canvas.polygon(
            np.stack([pool[0], mid[0], mid[2], pool[3]]), np.asarray(palette.pool) * 1.12, M_POOL, POOL
        )


def building_is_flooded(building: Building, flooded: np.ndarray, gsd_m: float) -> bool:
    """Whether flood water (`flooded` `(H, W)` bool) covers enough of a building and its surroundings."""
    ring = int(math.ceil(FLOODED_RING_M / gsd_m))
    pts = np.concatenate(building.parts)
    x0, y0 = np.maximum(np.floor(pts.min(0)).astype(int) - ring, 0)
    x1, y1 = np.ceil(pts.max(0)).astype(int) + ring + 1
    window = flooded[y0:y1, x0:x1]
    if window.size == 0:
        return False
    local = np.zeros(window.shape, np.uint8)
    for part in building.parts:
        cv2.fillConvexPoly(local, _fixed(part - (x0, y0)), 1, cv2.LINE_8, SHIFT)
    local = cv2.dilate(local, np.ones((2 * ring + 1, 2 * ring + 1), np.uint8))
    return float(window[local > 0].mean()) >= FLOODED_BUILDING_SHARE


def roof_facets(part: np.ndarray, roof: str) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """Facets of a roof over rectangle `part` `(4, 2)`: (polygon, outward unit vector or None if flat)."""
    a, b, c, d = part
    if np.linalg.norm(b - a) < np.linalg.norm(d - a):
        a, b, c, d = b, c, d, a
    if roof == "flat":
        return [(part, None)]
    # a-b is a long side; the ridge runs along it through the centre.
    along = (b - a) / np.linalg.norm(b - a)
    across = (a - d) / np.linalg.norm(a - d)
    if roof == "gable":
        m_ad, m_bc = (a + d) / 2, (b + c) / 2
        return [(np.stack([a, b, m_bc, m_ad]), across), (np.stack([d, c, m_bc, m_ad]), -across)]
    # Hip: 45-degree ends, so the ridge is shorter than the long side by the short side.
    centre = part.mean(0)
    half_ridge = max(np.linalg.norm(b - a) - np.linalg.norm(d - a), 0.0) / 2
    r0, r1 = centre - half_ridge * along, centre + half_ridge * along
    return [
        (np.stack([a, b, r1, r0]), across),
        (np.stack([d, c, r1, r0]), -across),
        (np.stack([a, d, r0]), -along),
        (np.stack([b, c, r1]), along),
    ]


#: Rooftop units on flat roofs: (position along, position across) as fractions of the sides.
ROOFTOP_UNITS = ((-0.25, -0.2), (0.1, 0.15), (0.3, -0.1))


def paint_buildings(
    canvas: Canvas, layout: Layout, palette: Palette, flooded: np.ndarray, gsd_m: float
) -> None:
    """Roofs lit facet by facet, their cast shadows, and the flooded / non-flooded label."""
    to_sun = palette.to_sun
    for building in layout.buildings:
        is_flooded = building_is_flooded(building, flooded, gsd_m)
        label = BUILDING_FLOODED if is_flooded else BUILDING
        for part in building.parts:
            canvas.prism_shadow(part, -to_sun * building.height_px * palette.shadow_length)
        color = np.asarray(building.color)
        if is_flooded:
            color = color + (np.asarray(palette.flood) - color) * FLOODED_ROOF_WASH
        for part in building.parts:
            for facet, outward in roof_facets(part, building.roof):
                light = 1.0 if outward is None else 1.0 + 0.22 * float(np.dot(outward, to_sun))
                canvas.polygon(facet, color * light, M_ROOF, label)
            if building.roof == "flat":
                canvas.polyline(np.concatenate([part, part[:1]]), 0.6 / gsd_m, color * 0.75, M_ROOF, label)
                along, across = part[1] - part[0], part[3] - part[0]
                for k, (fa, fc) in enumerate(ROOFTOP_UNITS):
                    size_px = (2.0 + k) / gsd_m
                    unit = _square(part.mean(0) + fa * along + fc * across, size_px, along)
                    canvas.polygon(unit, color * 1.08, M_ROOF, label)


def _square(centre: np.ndarray, size_px: float, along: np.ndarray) -> np.ndarray:
    u = along / np.linalg.norm(along) * size_px / 2
    v = np.array([-u[1], u[0]])
    return np.stack([centre - u - v, centre + u - v, centre + u + v, centre - u + v])


def _band(corners: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """The part of a car `(4, 2)` between fractions t0 and t1 of its length (0 = back)."""
    back_left, front_left, front_right, back_right = corners
    left, right = front_left - back_left, front_right - back_right
    return np.stack(
        [back_left + t0 * left, back_left + t1 * left, back_right + t1 * right, back_right + t0 * right]
    )


def paint_vehicles(canvas: Canvas, layout: Layout, palette: Palette, gsd_m: float) -> None:
    """Car bodies with a dark windscreen and rear window, and their shadows."""
    offset = -palette.to_sun * CAR_HEIGHT_M / gsd_m * palette.shadow_length
    for car in layout.vehicles:
        canvas.prism_shadow(car.corners, offset)
        canvas.polygon(car.corners, car.color, M_CAR, VEHICLE)
        canvas.polygon(_band(car.corners, 0.58, 0.74), GLASS, M_CAR, VEHICLE)
        canvas.polygon(_band(car.corners, 0.14, 0.24), GLASS, M_CAR, VEHICLE)


def paint_crowns(canvas: Canvas, layout: Layout, palette: Palette) -> None:
    """Tree crowns, dark at the rim and lit on the sun's side, lowest first; and their shadows."""
    to_sun = palette.to_sun
    for crown in layout.crowns:
        offset = -to_sun * crown.height_px * CROWN_SHADOW_HEIGHT * palette.shadow_length
        canvas.disc_shadow((crown.x + offset[0], crown.y + offset[1]), crown.radius_px * 0.9)
    for crown in sorted(layout.crowns, key=lambda k: k.height_px):
        centre, r = np.array([crown.x, crown.y]), crown.radius_px
        color = np.asarray(crown.color)
        canvas.disc(centre, r, color * 0.7, M_TREE, TREE)
        canvas.disc(centre + to_sun * r * 0.18, r * 0.75, color)
        canvas.disc(centre + to_sun * r * 0.35, r * 0.35, color * 1.2)


def textured(canvas: Canvas, fields: Fields) -> np.ndarray:
    """Albedo times each material's texture: `(H, W, 3)` float32."""
    amp = TEXTURE[canvas.material]
    factor = amp[..., 0] * fields.patches
    factor += amp[..., 1] * fields.detail
    factor += amp[..., 2] * fields.foliage
    factor += 1.0
    return canvas.albedo * factor[..., None]


def flood(
    image: np.ndarray, canvas: Canvas, palette: Palette, fields: Fields, depth: np.ndarray
) -> np.ndarray:
    """Muddy water over `image` `(H, W, 3)` where `depth` `(H, W)` in 0..1 is positive (0 = dry)."""
    edge = np.float32(FLOOD_EDGE_OPACITY)
    alpha = FLOOD_OPACITY[canvas.material] * np.where(depth > 0, edge + (1 - edge) * depth, 0).astype(
        np.float32
    )
    water = fields.colour * np.float32(0.05)
    water += 1.0
    water = water[..., None] * np.asarray(palette.flood, np.float32)
    water -= image
    water *= alpha[..., None]
    water += image
    return water


def flood_labels(labels: np.ndarray, flooded: np.ndarray) -> None:
    """In place: ground under flood water becomes water, roads become flooded roads."""
    labels[flooded & ((labels == GRASS) | (labels == BACKGROUND))] = WATER
    labels[flooded & (labels == ROAD)] = ROAD_FLOODED


def shaded(image: np.ndarray, canvas: Canvas, palette: Palette) -> np.ndarray:
    """Darken shadow receivers under cast shadows (soft-edged)."""
    soft = cv2.GaussianBlur(canvas.shadow, (0, 0), 1.2).astype(np.float32)
    soft *= RECEIVES_SHADOW[canvas.material] * np.float32(-palette.shadow_strength / 255.0)
    soft += 1.0
    image *= soft[..., None]
    return image


def camera_response(image: np.ndarray, palette: Palette, fields: Fields) -> np.ndarray:
    """White balance and haze, optics blur, sensor grain: float `(H, W, 3)` -> uint8."""
    gains = np.asarray(palette.white_balance, np.float32) * (1.0 - palette.haze)
    affine = np.hstack([np.diag(gains), np.full((3, 1), palette.haze * 200.0, np.float32)])
    image = cv2.transform(image, affine)
    image = cv2.GaussianBlur(image, (0, 0), 0.6)
    image += (palette.grain * fields.grain)[..., None]
    np.clip(image, 0, 255, out=image)
    return image.astype(np.uint8)
