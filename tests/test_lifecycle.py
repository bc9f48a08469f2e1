"""No node outlives its launcher, and every output file is complete or absent.

The fast tests cover the parts: the frame log's whole lines, the lifeline (with a real child
process), the launcher's stop signals. The slow ones stop real swarms (one follower, a few
frames in) the ways a swarm gets stopped: Ctrl-C, Ctrl-C on a launcher that inherited SIGINT
ignored (a background job of a non-interactive shell), SIGTERM, SIGKILL, and a leader that
dies. The time limits are deadlines of the behaviour, with margin, not speed figures.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from skyseg_edge.nodes.interrupts import Interrupted, StopSignals
from skyseg_edge.nodes.lifeline import LIFELINE_ENV, Lifeline
from skyseg_edge.nodes.records import FrameLog, FrameLogTail, read_frame_records, trim_frame_log
from swarm_support import frames_written, processes_mentioning, random_weights, skyseg, start, stop_all, wait_for

#: Seconds after a stop signal to the launcher by which no node process may be left.
NO_NODE_LEFT_S = 5.0

# -- the frame log ---------------------------------------------------------------------------


def test_readers_skip_only_an_unfinished_last_line(tmp_path):
    path = tmp_path / "frames.jsonl"
    assert read_frame_records(path) == []
    path.write_text('{"frame": 0}\n{"frame": 1}\n{"fra')
    assert read_frame_records(path) == [{"frame": 0}, {"frame": 1}]
    path.write_text('{"frame": 0}\n{"fra\n{"frame": 2}\n')
    with pytest.raises(ValueError, match="line 2 is not a JSON record"):
        read_frame_records(path)  # a damaged whole line is an error, not a line being written


def test_a_tail_of_the_log_reads_each_whole_record_once(tmp_path):
    path = tmp_path / "frames.jsonl"
    tail = FrameLogTail(path)
    assert tail.read_new() == []  # no file yet
    path.write_text('{"frame": 0}\n{"fra')
    assert tail.read_new() == [{"frame": 0}]
    assert tail.read_new() == []  # the unfinished line waits
    with open(path, "a") as file:
        file.write('me": 1}\n{"frame": 2}\n')
    assert tail.read_new() == [{"frame": 1}, {"frame": 2}]
    with open(path, "a") as file:
        file.write('not json\n')
    with pytest.raises(ValueError, match="line 4 is not a JSON record"):
        tail.read_new()
    path.write_text('{"frame": 0}\n')  # rewritten shorter: read again from the start
    assert tail.read_new() == []
    replaced = tmp_path / "frames.jsonl.new"  # replaced (a rename: another inode), longer lines
    replaced.write_text("".join(f'{{"frame": {i}, "bytes": {{"x": 1}}}}\n' for i in range(4)))
    replaced.replace(path)
    assert tail.read_new() == [{"frame": i, "bytes": {"x": 1}} for i in (1, 2, 3)], "each record once"


def test_a_torn_last_line_is_trimmed_once_nobody_writes(tmp_path):
    path = tmp_path / "frames.jsonl"
    path.write_text('{"frame": 0}\n{"frame": 1, "sta')
    assert trim_frame_log(path)
    assert path.read_text() == '{"frame": 0}\n'
    assert not trim_frame_log(path) and not trim_frame_log(tmp_path / "absent.jsonl")


def test_a_reader_of_a_growing_log_sees_whole_records_only(tmp_path):
    log = FrameLog(tmp_path)
    big = {"frame": 0, "payload": "x" * 200_000}  # far more than one buffer of a buffered file
    seen: list[int] = []
    done = threading.Event()

    def read() -> None:
        while not done.is_set():
            records = read_frame_records(tmp_path / "frames.jsonl")
            assert all(r["payload"] == big["payload"] for r in records)
            seen.append(len(records))

    reader = threading.Thread(target=read)
    reader.start()
    for frame in range(40):
        log.add({**big, "frame": frame})
    done.set()
    reader.join()
    log.close()
    assert [r["frame"] for r in read_frame_records(tmp_path / "frames.jsonl")] == list(range(40))
    assert seen == sorted(seen)


def test_pictures_are_written_whole_under_their_own_name(tmp_path):
    import cv2
    import numpy as np

    from skyseg_edge.nodes.pictures import PictureWriter

    picture = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    writer = PictureWriter()
    writer.submit(tmp_path / "frames" / "frame-00000.png", lambda: picture)
    writer.close()
    assert [p.name for p in (tmp_path / "frames").iterdir()] == ["frame-00000.png"]
    written = cv2.imread(str(tmp_path / "frames" / "frame-00000.png"))
    assert np.array_equal(written[..., ::-1], picture)


# -- the lifeline ----------------------------------------------------------------------------

NODE = textwrap.dedent("""
    import sys, threading, time
    from skyseg_edge.nodes.lifeline import watch_lifeline
    stop = threading.Event()
    print(watch_lifeline(stop, grace_s=1.0, on_exit=lambda: print("last words", flush=True)), flush=True)
    if sys.argv[1] == "obeys":
        stop.wait()
        print("stopped", flush=True)
    else:
        time.sleep(60)  # a node stuck in a long step: only os._exit ends it
""")


@pytest.mark.parametrize("kind", ["obeys", "stuck"])
def test_a_node_ends_when_its_launcher_is_gone(kind):
    lifeline = Lifeline()
    child = subprocess.Popen([sys.executable, "-c", NODE, kind], stdout=subprocess.PIPE, text=True,
                             env={**os.environ, **lifeline.environment()}, pass_fds=lifeline.pass_fds)
    try:
        assert child.stdout.readline() == "True\n"  # it found the lifeline
        time.sleep(0.5)
        assert child.poll() is None  # the lifeline holds
        cut = time.monotonic()
        lifeline.close()  # what the kernel does when the launcher exits, however it exits
        child.wait(timeout=10)
        elapsed_s = time.monotonic() - cut
    finally:
        child.kill()
    rest = child.stdout.read()
    if kind == "obeys":
        assert child.returncode == 0 and rest == "stopped\n" and elapsed_s < 5.0  # before the grace ran out
    else:
        assert child.returncode == 1 and rest == "last words\n" and 0.9 < elapsed_s < 5.0


def test_a_node_started_by_hand_has_no_lifeline(monkeypatch):
    from skyseg_edge.nodes.lifeline import watch_lifeline

    monkeypatch.delenv(LIFELINE_ENV, raising=False)
    assert watch_lifeline(threading.Event()) is False


# -- the launcher's stop signals -------------------------------------------------------------


def test_the_first_stop_signal_raises_even_if_sigint_was_ignored_and_later_ones_only_hurry():
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a background job inherits it
    try:
        with StopSignals() as signals:
            with pytest.raises(Interrupted) as raised:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(5)
            assert raised.value.signum == signal.SIGINT and signals.received == signal.SIGINT
            signals.hurry.clear()
            os.kill(os.getpid(), signal.SIGTERM)  # does not raise: the stop is under way
            assert signals.hurry.wait(5) and signals.received == signal.SIGINT
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_stopping_turns_the_first_signal_into_a_hurry():
    with StopSignals() as signals:
        signals.stopping()
        os.kill(os.getpid(), signal.SIGHUP)
        assert signals.hurry.wait(5) and signals.received == signal.SIGHUP


def test_a_status_is_settled_failed_only_where_the_leader_did_not_end_it(tmp_path):
    from skyseg_edge.status import read_status, settle_status

    (tmp_path / "flying").mkdir()
    (tmp_path / "flying" / "status.json").write_text(json.dumps({"state": "flying", "alive": [1]}))
    settle_status(tmp_path / "flying", "the leader was killed by SIGKILL")
    assert read_status(tmp_path / "flying") == {"state": "failed", "alive": [1],
                                                 "reason": "the leader was killed by SIGKILL"}
    settle_status(tmp_path / "never-started", "it never started")
    assert read_status(tmp_path / "never-started") == {"state": "failed", "reason": "it never started"}
    (tmp_path / "done").mkdir()
    (tmp_path / "done" / "status.json").write_text(json.dumps({"state": "done"}))
    settle_status(tmp_path / "done", "stopped", override=True)
    assert read_status(tmp_path / "done") == {"state": "done"}
    settle_status(tmp_path / "flying", "stopped by SIGINT")  # the leader's own failure stays ...
    assert read_status(tmp_path / "flying")["reason"] == "the leader was killed by SIGKILL"
    settle_status(tmp_path / "flying", "stopped by SIGINT", override=True)  # ... unless the caller stopped it
    assert read_status(tmp_path / "flying")["reason"] == "stopped by SIGINT"


# -- real swarms -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return random_weights(tmp_path_factory.mktemp("weights"))


def fly(out, weights, *, frames="30", **popen):
    """A 1-follower swarm that flies far longer than the tests wait; its Popen once it flies."""
    leader, follower = weights
    swarm = start(skyseg("swarm", "--followers", "1", "--frames", frames, "--out", str(out), "--quiet",
                         "--no-pictures", "--leader-weights", str(leader), "--follower-weights", str(follower)),
                  out.parent / f"{out.name}-swarm.log", **popen)
    try:
        wait_for(lambda: len(frames_written(out)) >= 1, 240, "the first frame")
    except BaseException:
        stop_all([swarm])
        raise
    return swarm


def nodes_of(out) -> list[tuple[int, str]]:
    """The node processes of the mission in `out` (their command lines name it), the launcher aside."""
    return [(pid, cmdline) for pid, cmdline in processes_mentioning(str(out)) if " swarm " not in cmdline]


def wait_until_no_node(out, since: float) -> float:
    """Seconds from `since` until no node of `out` is left; fails past NO_NODE_LEFT_S."""
    while nodes_of(out):
        if time.monotonic() - since > NO_NODE_LEFT_S:
            raise AssertionError(f"nodes left {NO_NODE_LEFT_S} s after the signal: {nodes_of(out)}")
        time.sleep(0.05)
    return time.monotonic() - since


def ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


STOPS = {
    "SIGINT": (signal.SIGINT, {}, 130),
    "SIGINT-inherited-ignored": (signal.SIGINT, {"preexec_fn": ignore_sigint}, 130),
    "SIGTERM": (signal.SIGTERM, {}, 143),
    "SIGKILL": (signal.SIGKILL, {}, -signal.SIGKILL),
}


@pytest.mark.slow
@pytest.mark.parametrize("how", list(STOPS))
def test_a_stopped_launcher_leaves_no_node_process(how, tmp_path, weights):
    signum, popen, expected_code = STOPS[how]
    out = tmp_path / "out"
    swarm = fly(out, weights, **popen)
    try:
        assert len(nodes_of(out)) == 2  # the leader and the follower, mid-mission
        sent = time.monotonic()
        swarm.send_signal(signum)
        wait_until_no_node(out, sent)
        assert swarm.wait(timeout=NO_NODE_LEFT_S) == expected_code
    finally:
        stop_all([swarm])
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "failed" and status["reason"], status
    text = (out / "frames.jsonl").read_text()
    assert text.endswith("\n") and frames_written(out)  # whole lines only
    assert not list(out.glob("*.partial"))
    if (out / "summary.json").exists():  # the leader's own summary of the frames it flew, whole
        assert json.loads((out / "summary.json").read_text())["frames"] < 30
    if how != "SIGKILL":
        assert f"stopped by {signal.Signals(signum).name}" in (tmp_path / "out-swarm.log").read_text()


@pytest.mark.slow
def test_a_leader_that_dies_ends_the_mission_as_failed_with_the_reason(tmp_path, weights):
    out = tmp_path / "out"
    swarm = fly(out, weights)
    try:
        leaders = [pid for pid, cmdline in nodes_of(out) if " leader " in cmdline]
        assert len(leaders) == 1
        os.kill(leaders[0], signal.SIGKILL)
        killed = time.monotonic()
        assert swarm.wait(timeout=30) == 1
        wait_until_no_node(out, killed)
    finally:
        stop_all([swarm])
    status = json.loads((out / "status.json").read_text())
    assert status == {**status, "state": "failed", "reason": "the leader was killed by SIGKILL"}
    assert "error: the leader was killed by SIGKILL" in (tmp_path / "out-swarm.log").read_text()
    assert (out / "frames.jsonl").read_text().endswith("\n")
