"""What docs/benchmarks.md and the README promise about the bench's files: which suites write
PNG plots, and when a failed suite still writes its JSON."""

from __future__ import annotations

import json
import types

import pytest

from bench import algorithms, latency, models, overhead, scaling, transport, volume
from bench.harness import BenchError, FigureMismatch, Options, run_suite


def test_the_mission_suites_draw_plots_and_the_others_none():
    assert all(hasattr(suite, "draw") for suite in (volume, latency, scaling, overhead))
    assert not any(hasattr(suite, "draw") for suite in (transport, models, algorithms))


def fake_suite(measure, draw=None):
    suite = types.SimpleNamespace(NAME="fake", TITLE="Fake", measure=measure, markdown=lambda result: "table")
    if draw is not None:
        suite.draw = draw
    return suite


def test_a_figure_mismatch_still_writes_the_json_with_its_error(tmp_path):
    def measure(options):
        raise FigureMismatch("bytes per follower differ", {"figure": 1})

    record, _ = run_suite(fake_suite(measure), Options(out_dir=tmp_path, stamp="s"))
    written = json.loads((tmp_path / "fake-s.json").read_text())
    assert written["error"] == record["error"] == "bytes per follower differ"
    assert written["result"] == {"figure": 1} and written["plots"] == []


def test_a_failed_suite_writes_nothing(tmp_path):
    def measure(options):
        raise BenchError("the mission failed")

    with pytest.raises(BenchError):
        run_suite(fake_suite(measure), Options(out_dir=tmp_path, stamp="s"))
    assert list(tmp_path.iterdir()) == []


def test_a_suite_that_draws_lists_its_plots(tmp_path):
    def draw(result, prefix):
        path = prefix.with_name(prefix.name + "-cdf.png")
        path.write_bytes(b"png")
        return [path]

    record, _ = run_suite(fake_suite(lambda options: {"x": 1}, draw), Options(out_dir=tmp_path, stamp="s"))
    assert record["plots"] == ["fake-s-cdf.png"] and record["error"] is None
    assert json.loads((tmp_path / "fake-s.json").read_text())["plots"] == ["fake-s-cdf.png"]
