"""`skyseg-edge models`: the JSON rows, the table, and size parsing."""

from __future__ import annotations

import argparse
import json

import pytest

from skyseg_edge.cli import main
from skyseg_edge.commands.models import parse_size
from skyseg_edge.models import MODEL_NAMES

JSON_KEYS = {
    "name", "params", "fp16_bytes", "bn_layers", "bn_channels", "ln_layers", "gflops", "output_shape", "stage_grids",
    "latency_ms",
}


@pytest.fixture(scope="module")
def json_rows():
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["models", "--size", "96x64", "--classes", "23", "--threads", "2", "--runs", "1", "--json", "-"]) == 0
    return json.loads(out.getvalue())


def test_json_lists_every_model_with_the_documented_keys(json_rows):
    assert [row["name"] for row in json_rows] == list(MODEL_NAMES)
    assert all(JSON_KEYS <= set(row) for row in json_rows)


def test_json_figures_are_the_models_own(json_rows):
    rows = {row["name"]: row for row in json_rows}
    deeplab, b1 = rows["deeplabv3plus-mobilenetv2"], rows["segformer-b1"]
    assert (deeplab["params"], deeplab["bn_layers"], deeplab["bn_channels"]) == (5_816_567, 60, 17_872)
    assert deeplab["ln_layers"] == 0
    assert (b1["params"], b1["bn_layers"], b1["ln_layers"]) == (13_683_159, 1, 30)
    assert b1["output_shape"] == deeplab["output_shape"] == [1, 23, 16, 24]
    assert b1["stage_grids"] == [[16, 24], [8, 12], [4, 6], [2, 3]]
    assert deeplab["stage_grids"] is None
    for row in json_rows:
        assert row["gflops"] > 0 and row["latency_ms"] > 0 and row["fp16_bytes"] > 2 * row["params"]


def test_table_has_one_row_per_model(capsys):
    assert main(["models", "--size", "64x64", "--runs", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("input 64x64")
    assert [line.split()[0] for line in lines[2:]] == list(MODEL_NAMES)


def test_size_is_width_by_height():
    assert parse_size("600x400") == (400, 600)
    assert parse_size("1200X800") == (800, 1200)


@pytest.mark.parametrize("text", ["600", "600x", "x400", "600x400x3", "-600x400", "axb", "16x16"])
def test_bad_size_is_a_clear_error(text):
    with pytest.raises(argparse.ArgumentTypeError, match="600x400|at least 32"):
        parse_size(text)


def test_bad_size_on_the_command_line_exits_with_usage(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["models", "--size", "600by400"])
    assert exit_info.value.code == 2
    assert "expected WIDTHxHEIGHT" in capsys.readouterr().err
