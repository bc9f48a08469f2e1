"""Weather that changes: a stream that flies from clear into weather at a stated scene, and a
corruption whose strength varies across the scene (`world.Weather`); and a World's scene cache,
which keeps the scenes of different data sets apart."""

from __future__ import annotations

import numpy as np
import pytest

from skyseg_edge.world import Weather, World

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scene_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("scenes")


def world(scene_cache, weather: Weather) -> World:
    return World("synthetic", "test", weather=weather, cache_dir=scene_cache)


def test_scenes_before_the_onset_are_clear_and_from_it_on_in_the_weather(scene_cache):
    switching = world(scene_cache, Weather("fog", 5, onset_scene=1))
    clear, foggy = world(scene_cache, Weather()), world(scene_cache, Weather("fog", 5))
    np.testing.assert_array_equal(switching.leader_image(0), clear.leader_image(0))
    np.testing.assert_array_equal(switching.leader_image(1), foggy.leader_image(1))
    assert not np.array_equal(foggy.leader_image(0), clear.leader_image(0))
    box = switching.cells(1)[3]
    np.testing.assert_array_equal(switching.follower_image(1, box), foggy.follower_image(1, box))
    np.testing.assert_array_equal(switching.single_uav_image(0), clear.single_uav_image(0))


def test_a_gradient_blends_clear_and_corrupted_by_each_columns_ground_position(scene_cache):
    """Leader: column x of W weighs the corrupted capture by (x + 0.5) / W. A follower's capture
    reads the weight of its box's ground position, so the east cell sees more of the weather."""
    graded = world(scene_cache, Weather("frost", 5, gradient=True))
    clear, frosty = world(scene_cache, Weather()), world(scene_cache, Weather("frost", 5))
    clean, full = clear.leader_image(0).astype(np.float64), frosty.leader_image(0).astype(np.float64)
    width = clean.shape[1]
    weight = ((np.arange(width) + 0.5) / width)[None, :, None]
    expected = np.rint(clean + weight * (full - clean))
    assert np.abs(graded.leader_image(0) - expected).max() <= 1  # float32 rounding at .5
    west, east = graded.cells(0)[0], graded.cells(0)[1]  # the 2x2 grid's top row
    shift = {name: np.abs(graded.follower_image(0, box).astype(np.float64)
                          - clear.follower_image(0, box).astype(np.float64)).mean()
             for name, box in (("west", west), ("east", east))}
    full_shift = np.abs(frosty.follower_image(0, east).astype(np.float64)
                        - clear.follower_image(0, east).astype(np.float64)).mean()
    assert shift["west"] < 0.5 * shift["east"] < 0.5 * full_shift, shift


def test_a_negative_onset_is_refused():
    with pytest.raises(ValueError, match="onset scene must be 0 or more"):
        Weather("snow", 5, onset_scene=-1)


def test_one_scene_cache_keeps_the_scenes_of_two_data_sets_apart(tmp_path):
    suburban = World("synthetic", "val", cache_dir=tmp_path).leader_image(0)
    districts = World("districts", "val", cache_dir=tmp_path).leader_image(0)
    assert not np.array_equal(suburban, districts)
    np.testing.assert_array_equal(World("synthetic", "val", cache_dir=tmp_path).leader_image(0), suburban)
    assert {path.name.split("-")[0] for path in tmp_path.iterdir()} == {"synthetic_0", "districts_0"}
