"""The progress bar (skyseg_edge.progress): whole lines off a terminal, fields after the bar."""

from __future__ import annotations

import io

from skyseg_edge.progress import Progress


def test_off_a_terminal_every_refresh_is_a_whole_line_with_the_fields():
    stream = io.StringIO()
    with Progress(4, "swarm", stream=stream, log_every_s=0) as bar:
        for _ in range(4):
            bar.update(1, mIoU=0.771234, alive="3/3")
        bar.set(lost="follower-1")
    text = stream.getvalue()
    assert "\r" not in text and text.endswith("\n")
    lines = text.splitlines()
    assert lines[0].startswith("swarm") and "0/4" in lines[0]
    assert "4/4" in lines[-1] and "mIoU=0.7712" in lines[-1] and "lost=follower-1" in lines[-1]
    assert bar.count == 4


def test_off_a_terminal_lines_come_at_most_every_log_every_s():
    stream = io.StringIO()
    with Progress(1000, "training", stream=stream, log_every_s=3600) as bar:
        for _ in range(999):
            bar.update(1)
    assert len(stream.getvalue().splitlines()) <= 3, "the first line, the last, nothing between"


def test_a_disabled_bar_writes_nothing_and_still_counts():
    stream = io.StringIO()
    with Progress(3, "quiet", stream=stream, enabled=False, initial=1) as bar:
        bar.update(2, x=1)
    assert stream.getvalue() == "" and bar.count == 3
