"""Class tables, palettes, the geo-reference and GPS boxes."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skyseg_edge.data import FLOODNET_CLASSES, IGNORE_INDEX, SDD_CLASSES, Box, GeoReference, colorize, palette


def test_floodnet_classes_are_the_ten_in_label_file_order():
    assert FLOODNET_CLASSES == (
        "background",
        "building-flooded",
        "building-non-flooded",
        "road-flooded",
        "road-non-flooded",
        "water",
        "tree",
        "vehicle",
        "pool",
        "grass",
    )


def test_sdd_has_23_classes_starting_with_unlabeled():
    assert len(SDD_CLASSES) == 23 and len(set(SDD_CLASSES)) == 23
    assert SDD_CLASSES[0] == "unlabeled" and SDD_CLASSES[17] == "car" and SDD_CLASSES[-1] == "obstacle"
    assert IGNORE_INDEX == 255


@pytest.mark.parametrize("n", [1, 10, 23, 40])
def test_palette_has_one_distinct_colour_per_class(n):
    colors = palette(n)
    assert colors.shape == (n, 3) and colors.dtype == np.uint8
    assert len({tuple(c) for c in colors}) == n


def test_colorize_maps_classes_and_ignore():
    labels = np.array([[0, 9], [IGNORE_INDEX, 7]], np.uint8)
    rgb = colorize(labels)
    assert rgb.shape == (2, 2, 3) and rgb.dtype == np.uint8
    assert (rgb[0, 1] == palette(10)[9]).all() and (rgb[1, 1] == palette(10)[7]).all()
    assert (rgb[1, 0] == 255).all()
    assert (colorize(np.array([[22]]), num_classes=23)[0, 0] == palette(23)[22]).all()


def test_colorize_rejects_labels_outside_the_classes():
    with pytest.raises(ValueError, match="outside 0..9"):
        colorize(np.array([[10]], np.uint8))


GEO = GeoReference(29.76, -95.37, 0.3)


@settings(max_examples=200, deadline=None)
@given(
    lat=st.floats(-80, 80),
    lon=st.floats(-179, 179),
    gsd=st.floats(0.005, 2.0),
    x=st.floats(-100, 6100),
    y=st.floats(-100, 4100),
)
def test_pixel_gps_pixel_round_trip_is_within_half_a_pixel(lat, lon, gsd, x, y):
    geo = GeoReference(lat, lon, gsd)
    x2, y2 = geo.gps_to_pixel(*geo.pixel_to_gps(x, y))
    assert abs(x2 - x) < 0.5 and abs(y2 - y) < 0.5
    assert abs(x2 - x) < 1e-6 and abs(y2 - y) < 1e-6  # in fact exact to float64 rounding


def test_geo_is_north_up_with_the_origin_at_the_top_left_corner():
    assert GEO.pixel_to_gps(0, 0) == (29.76, -95.37)
    lat_down, lon_right = GEO.pixel_to_gps(100, 100)
    assert lat_down < 29.76 and lon_right > -95.37
    # 1000 px at 0.3 m is 300 m: about 0.0027 degrees of latitude.
    lat, _ = GEO.pixel_to_gps(0, 1000)
    assert (29.76 - lat) * 110_850 == pytest.approx(300, rel=0.002)


def test_geo_conversions_are_vectorised():
    xs, ys = np.array([0.0, 10.5, 2400.0]), np.array([0.0, 3.25, 1600.0])
    lat, lon = GEO.pixel_to_gps(xs, ys)
    assert lat.shape == (3,) and lon.shape == (3,)
    x2, y2 = GEO.gps_to_pixel(lat, lon)
    np.testing.assert_allclose(x2, xs, atol=1e-6)
    np.testing.assert_allclose(y2, ys, atol=1e-6)


def test_geo_rejects_impossible_values():
    with pytest.raises(ValueError):
        GeoReference(95.0, 0.0, 0.3)
    with pytest.raises(ValueError):
        GeoReference(10.0, 0.0, 0.0)


@settings(max_examples=100, deadline=None)
@given(x0=st.integers(0, 2000), y0=st.integers(0, 1500), w=st.integers(1, 1200), h=st.integers(1, 800))
def test_box_travels_as_gps_corners_and_comes_back_exactly(x0, y0, w, h):
    box = Box(x0, y0, x0 + w, y0 + h)
    corners = box.to_gps(GEO)
    assert len(corners) == 4 and all(len(c) == 2 for c in corners)
    assert Box.from_gps(corners, GEO) == box
    assert (box.width, box.height) == (w, h)


def test_box_rejects_corners_out_of_order():
    with pytest.raises(ValueError):
        Box(10, 0, 5, 4)


def test_float32_gps_corners_lose_about_a_pixel():
    # Why corners travel as float64: float32 longitudes near -95 degrees move in 7.6e-6 degree steps.
    box = Box(1201, 801, 2399, 1599)
    corners32 = np.asarray(box.to_gps(GEO), np.float32).astype(np.float64)
    x, y = GEO.gps_to_pixel(corners32[:, 0], corners32[:, 1])
    expected_x, expected_y = np.array([1201, 2399, 2399, 1201]), np.array([801, 801, 1599, 1599])
    assert max(np.abs(x - expected_x).max(), np.abs(y - expected_y).max()) > 0.1


def test_the_class_colours_in_docs_data_md_are_the_palettes():
    import re
    from pathlib import Path

    from skyseg_edge.data.classes import FLOODNET_CLASSES, FLOODNET_PALETTE

    text = (Path(__file__).resolve().parents[1] / "docs" / "data.md").read_text()
    rows = re.findall(r"^\| (\d+) \| ([\w-]+) \| `#([0-9a-f]{6})` \|$", text, re.MULTILINE)
    assert [(int(i), name, tuple(bytes.fromhex(rgb))) for i, name, rgb in rows] == [
        (i, name, tuple(colour)) for i, (name, colour) in enumerate(zip(FLOODNET_CLASSES, FLOODNET_PALETTE))]
