"""The world of districts (`data.districts`, spec `districts[:SEED[:N]]`): built quarters beside
fields, forest and water, so the cells of the leader's grid differ in what detail can win."""

from __future__ import annotations

import numpy as np
import pytest

from skyseg_edge.data import FLOODNET_CLASSES, open_dataset, selection_cells
from skyseg_edge.data.datasets import DatasetError
from skyseg_edge.data import layout as lay
from skyseg_edge.data.districts import BUILT_KINDS, DISTRICT_KINDS, OPEN_KINDS, build_district_layout, district_map
from skyseg_edge.data.scenes import DEFAULT_SCENE_HW, SCENE_GSD_M, generate_scene

#: Classes whose objects the leader's 4x coarser view loses: vehicles and pools (13-40 px).
SMALL = [FLOODNET_CLASSES.index("vehicle"), FLOODNET_CLASSES.index("pool")]
SCENES = 8


def test_every_scene_has_a_built_and_an_open_district_and_every_kind_occurs():
    seen = set()
    for index in range(40):
        kinds = {DISTRICT_KINDS[k] for k in np.unique(district_map(np.random.default_rng(index), (401, 601)))}
        assert kinds & set(BUILT_KINDS) and kinds & set(OPEN_KINDS), kinds
        seen |= kinds
    assert seen == set(DISTRICT_KINDS)


def test_every_scene_has_one_town_of_one_built_kind_on_5_to_20_percent_of_it():
    built = [DISTRICT_KINDS.index(k) for k in BUILT_KINDS]
    for index in range(40):
        districts = district_map(np.random.default_rng(index), (101, 151))
        town = np.isin(districts, built)
        assert len(np.unique(districts[town])) == 1
        assert 0.05 <= town.mean() <= 0.20, (index, town.mean())


def test_every_town_has_buildings():
    """Lakes take only their own ground: a town on a lake's shore is built, not left empty."""
    for index in range(12):
        layout, districts = build_district_layout(np.random.default_rng(index), DEFAULT_SCENE_HW, SCENE_GSD_M,
                                                  greens=[(60, 110, 50)])
        town = np.isin(districts, [DISTRICT_KINDS.index(k) for k in BUILT_KINDS])
        centres = np.array([part.mean(0) for building in layout.buildings for part in building.parts]).reshape(-1, 2)
        rows, cols = (np.clip(centres[:, axis] / lay.OCCUPANCY_SCALE, 0, town.shape[1 - axis] - 1).astype(int)
                      for axis in (1, 0))
        inside = town[rows, cols]
        assert inside.any(), index


def test_the_spec_names_the_world_its_seed_and_length():
    districts = open_dataset("districts:3:7", "val")
    assert (districts.world, districts.seed, len(districts), districts.name) == ("districts", 3, 7, "districts:3")
    assert open_dataset("synthetic", "val").world == "suburban"
    with pytest.raises(DatasetError, match=r"districts\[:SEED\[:N\]\]"):
        open_dataset("districts:x", "val")
    with pytest.raises(ValueError, match="valid: suburban, districts"):
        generate_scene(0, 0, world="city")


@pytest.mark.slow
def test_district_scenes_are_pure_and_their_richest_cell_holds_most_small_objects():
    """Mean over scenes of the share of a scene's small-object pixels in its richest 2x2 cell:
    at least 0.6 in the world of districts (a quarter if they were spread evenly; the suburban
    world: 0.34). Generation is pure: a scene made twice is the same."""
    first, again = (generate_scene(0, 1_000_000, world="districts") for _ in range(2))
    np.testing.assert_array_equal(first.labels, again.labels)
    np.testing.assert_array_equal(first.image, again.image)
    assert first.name == "districts-s0-1000000"
    shares = []
    for index in range(SCENES):
        labels = generate_scene(0, 1_000_000 + index, world="districts").labels
        small = [np.isin(labels[b.y0:b.y1, b.x0:b.x1], SMALL).sum() for b in selection_cells(labels.shape, (2, 2))]
        shares.append(max(small) / max(1, sum(small)))
    assert np.mean(shares) >= 0.6, shares
