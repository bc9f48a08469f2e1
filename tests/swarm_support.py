"""Helpers for the tests that start real swarm processes (imported by the tests, not collected)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch

from bench import nodes as bench_nodes
from skyseg_edge.adapt import record_bn_statistics, record_ln_statistics
from skyseg_edge.data import FLOODNET_CLASSES
from skyseg_edge.models import create, save_checkpoint
from skyseg_edge.nodes.records import read_frame_records

#: Small enough for CI, large enough that BN statistics travel between followers.
TEST_FRAMES = 3


def random_weights(tmp_dir: Path) -> tuple[Path, Path]:
    """Checkpoints for mission tests: random-init models with recorded source statistics.

    The runtime's behaviour (bytes, faults, equality with the in-process pipeline) does not
    depend on what the models learned, and random weights keep these tests independent of the
    shipped checkpoints.
    """
    leader, follower = tmp_dir / "leader.pt", tmp_dir / "follower.pt"
    if not leader.exists():
        torch.manual_seed(0)
        images = [torch.randn(1, 3, 400, 600) for _ in range(2)]
        model = create("segformer-b1", len(FLOODNET_CLASSES))
        save_checkpoint(leader, model, class_names=FLOODNET_CLASSES, norm_stats=record_ln_statistics(model, images))
        model = create("deeplabv3plus-mobilenetv2", len(FLOODNET_CLASSES))
        save_checkpoint(follower, model, class_names=FLOODNET_CLASSES, norm_stats=record_bn_statistics(model, images))
    return leader, follower


def skyseg(*args: str) -> list[str]:
    return [sys.executable, "-m", "skyseg_edge", *args]


def start(args: list[str], log: Path, **kwargs) -> subprocess.Popen:
    log.parent.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen(args, stdout=open(log, "w"), stderr=subprocess.STDOUT, start_new_session=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, **kwargs)


def stop_all(processes) -> None:
    for process in processes:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def frames_written(out_dir: Path) -> list[dict]:
    """The frame records the leader wrote so far (the log may still be growing)."""
    return read_frame_records(out_dir / "frames.jsonl")


def wait_for(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.1)


def processes_mentioning(text: str) -> list[tuple[int, str]]:
    """(pid, command line) of processes whose command line contains `text` (not this one),
    unreaped zombies included: a test counts those as left behind."""
    return bench_nodes.processes_mentioning(text, zombies=True)


def fly_killing_follower_2(out_dir: Path, weights: tuple[Path, Path], *, followers: int, frames: int,
                           after_frames: int, extra: tuple[str, ...] = ()) -> list[dict]:
    """A `swarm` mission (`--deadline-ms 8000`) whose follower 2 is killed (SIGKILL) once
    `after_frames` frames are written; its frame records once the launcher ended with 0."""
    leader, follower = weights
    swarm = start(skyseg("swarm", "--followers", str(followers), "--frames", str(frames), "--out", str(out_dir),
                         "--quiet", "--leader-weights", str(leader), "--follower-weights", str(follower),
                         "--no-pictures", "--deadline-ms", "8000", *extra), out_dir / "swarm.log")
    try:
        wait_for(lambda: len(frames_written(out_dir)) >= after_frames, 180, f"{after_frames} frame(s)")
        victims = [pid for pid, _ in processes_mentioning(str(out_dir / "follower-2.json"))]
        assert len(victims) == 1, "follower 2 is not running"
        os.kill(victims[0], signal.SIGKILL)
        assert swarm.wait(timeout=240) == 0, (out_dir / "swarm.log").read_text()
    finally:
        stop_all([swarm])
    return frames_written(out_dir)
