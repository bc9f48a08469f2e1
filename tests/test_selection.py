import numpy as np
import pytest
import torch

from skyseg_edge.selection import (
    SELECTORS,
    area_pool,
    attention_cell_scores,
    attention_map,
    cell_scores,
    entropy_cell_scores,
    oracle_cell_scores,
    token_scores,
    top_k_cells,
)
from skyseg_edge.pipeline import assign_cells, selection_rng

#: Stage grids and reduced key grids of SegFormer-B1 at 600x400 (sr 8/4/2/1; heads 1/2/5/8).
STAGES_600x400 = [((100, 150), (12, 18), 1), ((50, 75), (12, 18), 2), ((25, 38), (12, 19), 5), ((13, 19), (13, 19), 8)]


def peaked_attention(stage_hw, key_hw, heads, diffuse_mask=None, rng=None):
    """Attention that is sharply peaked for every query except where diffuse_mask (stage grid) is
    True, where it is uniform over the keys."""
    queries, keys = stage_hw[0] * stage_hw[1], key_hw[0] * key_hw[1]
    rng = rng or np.random.default_rng(0)
    attention = np.full((heads, queries, keys), 1e-4)
    attention[:, np.arange(queries), rng.integers(0, keys, queries)] = 1.0
    if diffuse_mask is not None:
        attention[:, diffuse_mask.reshape(-1), :] = 1.0
    return attention / attention.sum(axis=-1, keepdims=True)


def blocks_for(diffuse_per_stage):
    """Two blocks per stage; diffuse_per_stage[k] is a (rows, cols) cell mask of the 2x2 grid
    made diffuse at stage k."""
    blocks = []
    for (stage_hw, key_hw, heads), cells in zip(STAGES_600x400, diffuse_per_stage):
        mask = np.zeros(stage_hw, bool)
        if cells is not None:
            row, col = cells
            rs = slice(row * stage_hw[0] // 2, (row + 1) * stage_hw[0] // 2)
            cs = slice(col * stage_hw[1] // 2, (col + 1) * stage_hw[1] // 2)
            mask[rs, cs] = True
        blocks += [peaked_attention(stage_hw, key_hw, heads, mask), peaked_attention(stage_hw, key_hw, heads, mask)]
    return blocks


STAGE_HW = [s[0] for s in STAGES_600x400]


def test_area_pool_equals_window_average_when_divisible():
    values = np.arange(16.0).reshape(4, 4)
    pooled = area_pool(values, (2, 2))
    assert pooled == pytest.approx(np.array([[2.5, 4.5], [10.5, 12.5]]))


def test_area_pool_weights_partial_tokens_when_not_divisible():
    values = np.array([[0.0, 0.0, 3.0]])
    pooled = area_pool(values, (1, 2))
    # Cell 0 covers tokens 0 and half of 1; cell 1 covers half of token 1 and token 2.
    assert pooled == pytest.approx(np.array([[0.0, 2.0]]))


def test_area_pool_preserves_the_mean_for_any_grid():
    values = np.random.default_rng(1).random((25, 38))
    for grid in [(2, 2), (3, 3), (3, 5), (1, 1), (13, 19)]:
        assert area_pool(values, grid).mean() == pytest.approx(values.mean())


def test_diffuse_attention_scores_higher_than_peaked():
    mask = np.zeros((13, 19), bool)
    mask[:, :5] = True
    scores = token_scores(torch.from_numpy(peaked_attention((13, 19), (13, 19), 8, mask)), (13, 19))
    assert scores.shape == (13, 19)
    assert scores[:, :5].min() > 0.9 and scores[:, 5:].max() < 0.2


@pytest.mark.parametrize("method", ["entropy", "peak", "received"])
def test_token_scores_shape_and_range(method):
    stage_hw, key_hw, heads = STAGES_600x400[2]
    scores = token_scores(peaked_attention(stage_hw, key_hw, heads), stage_hw, method)
    assert scores.shape == stage_hw
    assert np.isfinite(scores).all() and scores.min() >= 0 and scores.max() <= 1 + 1e-9


def test_token_scores_reject_wrong_grid():
    with pytest.raises(ValueError, match="queries"):
        token_scores(np.ones((1, 10, 4)) / 4, (3, 4))


@pytest.mark.parametrize("cell", [(0, 0), (0, 1), (1, 0), (1, 1)])
def test_map_high_in_one_cell_picks_that_cell(cell):
    blocks = blocks_for([cell] * 4)
    scores = attention_cell_scores(blocks, STAGE_HW, (2, 2))
    chosen = top_k_cells(scores, 1)
    assert (chosen[0].row, chosen[0].col) == cell


def test_weights_change_the_choice_when_stages_disagree():
    # Stages 1-2 say cell (0, 0), stages 3-4 say cell (1, 1).
    blocks = blocks_for([(0, 0), (0, 0), (1, 1), (1, 1)])
    late = top_k_cells(attention_cell_scores(blocks, STAGE_HW, (2, 2), (0.1, 0.2, 0.3, 0.4)), 1)[0]
    early = top_k_cells(attention_cell_scores(blocks, STAGE_HW, (2, 2), (0.4, 0.3, 0.2, 0.1)), 1)[0]
    assert (late.row, late.col) == (1, 1)
    assert (early.row, early.col) == (0, 0)


def test_channel_level_merge_averages_the_two_blocks():
    stage_hw = (13, 19)
    mask = np.zeros(stage_hw, bool)
    mask[:6] = True
    a, b = peaked_attention(stage_hw, stage_hw, 8, mask), peaked_attention(stage_hw, stage_hw, 8)
    fused = attention_map([a, b], [stage_hw], weights=(1.0,))
    assert fused == pytest.approx((token_scores(a, stage_hw) + token_scores(b, stage_hw)) / 2)


def test_non_divisible_grids_are_handled():
    blocks = blocks_for([(1, 0)] * 4)
    for grid in [(3, 3), (2, 3), (5, 7)]:
        scores = attention_cell_scores(blocks, STAGE_HW, grid)
        assert scores.shape == grid and np.isfinite(scores).all()
    cells = top_k_cells(attention_cell_scores(blocks, STAGE_HW, (2, 3)), 2)
    assert all(c.row == 1 for c in cells)


def test_top_k_orders_best_first_and_breaks_ties_by_index():
    scores = np.array([[0.5, 0.9], [0.5, 0.1]])
    cells = top_k_cells(scores, 3)
    assert [(c.row, c.col) for c in cells] == [(0, 1), (0, 0), (1, 0)]
    assert cells[0].score == 0.9
    with pytest.raises(ValueError):
        top_k_cells(scores, 5)


def test_entropy_selector_picks_the_uncertain_cell():
    probabilities = np.zeros((3, 40, 60))
    probabilities[0] = 1.0
    probabilities[:, 20:, 30:] = 1.0 / 3
    assert [(c.row, c.col) for c in top_k_cells(entropy_cell_scores(probabilities, (2, 2)), 1)] == [(1, 1)]


def test_oracle_picks_the_cells_where_the_coarse_map_is_wrong():
    truth = np.zeros((40, 60), np.int64)
    coarse = truth.copy()
    coarse[:20, 30:] = 1
    coarse[20:, :30][:5] = 1
    truth[0, 0] = 255
    coarse[0, 0] = 3
    cells = top_k_cells(oracle_cell_scores(coarse, truth, (2, 2)), 2)
    assert [(c.row, c.col) for c in cells] == [(0, 1), (1, 0)]


def test_the_oracle_weighs_a_wrong_pixel_by_the_miou_it_costs():
    # A 2x4 frame, one cell per column pair: classes 0 (ground), 1 (car), 2 (field).
    truth = np.array([[0, 1, 2, 2],
                      [0, 0, 2, 2]])
    coarse = np.array([[0, 0, 2, 0],
                       [0, 0, 2, 0]])
    # Confusion: I = (3, 0, 2), U = (3 + 3, 1, 4) = (6, 1, 4), IoU = (1/2, 0, 1/2).
    # The car pixel labelled ground: 1 / U_1 + IoU_0 / U_0 = 1 + 1/12; each field pixel labelled
    # ground: 1 / U_2 + IoU_0 / U_0 = 1/4 + 1/12. Cells are 2x2: the left holds the car pixel.
    scores = oracle_cell_scores(coarse, truth, (1, 2))
    np.testing.assert_allclose(scores, [[(1 + 1 / 12) / 4, 2 * (1 / 4 + 1 / 12) / 4]])
    # One wrong car pixel outweighs two wrong field pixels: the share of wrong pixels would pick the right cell.
    assert [(c.row, c.col) for c in top_k_cells(scores, 1)] == [(0, 0)]


def test_order_reverse_and_seeded_random():
    order = [(c.row, c.col) for c in top_k_cells(cell_scores("order", (2, 2)), 4)]
    reverse = [(c.row, c.col) for c in top_k_cells(cell_scores("reverse", (2, 2)), 4)]
    assert order == [(0, 0), (0, 1), (1, 0), (1, 1)] and reverse == order[::-1]
    first = cell_scores("random", (2, 2), rng=np.random.default_rng(7))
    again = cell_scores("random", (2, 2), rng=np.random.default_rng(7))
    assert np.array_equal(first, again)


def test_every_selector_is_reachable_and_unknown_ones_are_named():
    assert set(SELECTORS) == {"attention", "random", "order", "reverse", "entropy", "oracle"}
    with pytest.raises(ValueError, match="valid: attention"):
        cell_scores("best", (2, 2))
    with pytest.raises(ValueError, match="attention maps"):
        cell_scores("attention", (2, 2))


def test_token_scores_follow_their_formulas():
    rng = np.random.default_rng(3)
    attention = rng.random((2, 6, 6)) ** 4  # 2 heads, a 2x3 stage grid, keys unreduced (sr 1)
    attention /= attention.sum(axis=-1, keepdims=True)
    collision = -np.log((attention**2).sum(axis=-1)) / np.log(6)
    assert token_scores(attention, (2, 3), "entropy") == pytest.approx(collision.mean(axis=0).reshape(2, 3))
    assert token_scores(attention, (2, 3), "peak") == pytest.approx((1 - attention.max(axis=-1)).mean(axis=0).reshape(2, 3))
    received = attention.mean(axis=(0, 1)).reshape(2, 3)
    assert token_scores(attention, (2, 3), "received") == pytest.approx(received / received.max())


def test_the_default_stage_weights_are_the_papers_weighted_sum():
    blocks = blocks_for([(0, 0), (0, 1), (1, 0), None])
    per_stage = [(token_scores(blocks[2 * s], STAGE_HW[s]) + token_scores(blocks[2 * s + 1], STAGE_HW[s])) / 2
                 for s in range(4)]
    expected = sum(w * area_pool(m, STAGE_HW[3]) for w, m in zip((0.1, 0.2, 0.3, 0.4), per_stage))
    assert attention_map(blocks, STAGE_HW) == pytest.approx(expected)


def test_the_best_cell_goes_to_the_lowest_follower_id_and_extra_followers_get_none():
    cells = top_k_cells(np.array([[0.2, 0.9], [0.5, 0.1]]), 3)
    assignment = assign_cells(cells, [7, 2, 5, 9])
    assert {fid: (c.row, c.col) for fid, c in assignment.items()} == {2: (0, 1), 5: (1, 0), 7: (0, 0)}


def test_random_selection_is_seeded_per_frame():
    def scores(seed, frame):
        return cell_scores("random", (2, 2), rng=selection_rng(seed, frame))

    assert np.array_equal(scores(0, 5), scores(0, 5))
    assert not np.array_equal(scores(0, 5), scores(0, 6))
    assert not np.array_equal(scores(0, 5), scores(1, 5))


def test_the_command_line_choices_are_the_registries_keys_but_the_oracle():
    import argparse

    from skyseg_edge.config import add_mission_arguments
    from skyseg_edge.fusion import FUSION_METHODS

    parser = argparse.ArgumentParser()
    add_mission_arguments(parser)
    choices = {action.dest: list(action.choices) for action in parser._actions if action.choices is not None}
    assert choices["selector"] == [name for name in SELECTORS if name != "oracle"]
    assert choices["fusion"] == list(FUSION_METHODS) == ["replacement", "probability"]
    assert parser.parse_args([]).fusion == "probability" and parser.parse_args([]).selector == "attention"
