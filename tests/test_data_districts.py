"""The world of districts (`data.districts`, spec `districts[:SEED[:N]]`): built quarters beside
fields, forest and water, so the cells of the leader's grid differ in what detail can win."""

from __future__ import annotations

import numpy as np
import pytest

from skyseg_edge.data import FLOODNET_CLASSES, open_dataset, selection_cells
from skyseg_edge.data.datasets import DatasetError
from skyseg_edge.data.districts import BUILT_KINDS, DISTRICT_KINDS, OPEN_KINDS, district_map
from skyseg_edge.data.scenes import generate_scene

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


def test_the_spec_names_the_world_its_seed_and_length():
    districts = open_dataset("districts:3:7", "val")
    assert (districts.world, districts.seed, len(districts), districts.name) == ("districts", 3, 7, "districts:3")
    assert open_dataset("synthetic", "val").world == "suburban"
    with pytest.raises(DatasetError, match=r"districts\[:SEED\[:N\]\]"):
        open_dataset("districts:x", "val")
    with pytest.raises(ValueError, match="valid: suburban, districts"):
        generate_scene(0, 0, world="city")


@pytest.mark.slow
def test_district_scenes_are_pure_and_their_cells_differ_more_than_suburban_ones():
    """Per scene, the spread (largest minus smallest) over the 2x2 grid's cells of the share of
    small-object pixels: in the world of districts, on average, at least twice the suburban one."""
    first = generate_scene(0, 1_000_000, world="districts")
    again = generate_scene(0, 1_000_000, world="districts")
    np.testing.assert_array_equal(first.labels, again.labels)
    np.testing.assert_array_equal(first.image, again.image)
    assert first.name == "districts-s0-1000000"

    def spread(world: str) -> float:
        spreads = []
        for index in range(SCENES):
            labels = generate_scene(0, 1_000_000 + index, world=world).labels
            shares = [np.isin(labels[b.y0:b.y1, b.x0:b.x1], SMALL).mean() for b in selection_cells(labels.shape, (2, 2))]
            spreads.append(max(shares) - min(shares))
        return float(np.mean(spreads))

    districts, suburban = spread("districts"), spread("suburban")
    assert districts > 2 * suburban, (districts, suburban)
