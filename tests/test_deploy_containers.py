"""The compose swarm in real containers: the offline image built with podman, then
deploy/docker-compose.yml with the offline override flown through podman-compose.

Needs root, podman (with /etc/containers/containers.conf as docs/deployment.md gives it),
debootstrap (if the base image is missing) and podman-compose; `.ci/run` installs them.
Without them the test is skipped with the reason. It makes the images the offline way (the
wheelhouse, the Debian base if missing, the image with `--network=none`), flies 3 frames with the
shipped checkpoints, reads the leader's results from the volume, and ends with `down -v`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FRAMES = 3
PROJECT = f"skyseg-ci-{os.getpid()}"
COMPOSE_FILES = [ROOT / "deploy" / "docker-compose.yml", ROOT / "deploy" / "docker-compose.offline.yml"]
HEALTH_CHECKED = ("router", "follower-1", "follower-2", "follower-3")
#: The test checks what is counted, not timing: a deadline no loaded CI machine misses.
DEADLINE_MS = 60_000
#: The uid the image runs as (Dockerfile: user skyseg).
IMAGE_UID = 10001

pytestmark = [pytest.mark.containers, pytest.mark.slow]


def _missing() -> str | None:
    if os.geteuid() != 0:
        return "needs root (podman networks with fixed addresses, debootstrap)"
    for tool in ("podman", "podman-compose"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (.ci/run installs it)"
    return None


def podman(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(["podman", *args], capture_output=True, text=True, **kwargs)


def compose(files: list[Path], *args: str, **kwargs) -> subprocess.CompletedProcess:
    argv = ["podman-compose", "-p", PROJECT]
    for path in files:
        argv += ["-f", str(path)]
    return subprocess.run([*argv, *args], capture_output=True, text=True, **kwargs)


def left_behind() -> dict[str, list[str]]:
    """The project's containers, networks and volumes that podman still has."""
    label = f"label=io.podman.compose.project={PROJECT}"
    return {
        "containers": podman("ps", "-a", "--filter", label, "--format", "{{.Names}}").stdout.split(),
        "networks": [n for n in podman("network", "ls", "--format", "{{.Name}}").stdout.split()
                     if n.startswith(PROJECT)],
        "volumes": [v for v in podman("volume", "ls", "--format", "{{.Name}}").stdout.split()
                    if v.startswith(PROJECT)],
    }


def check_health_while_running(healthy: dict[str, bool], answers: dict[str, str], done: threading.Event) -> None:
    """Run each service's health check (podman does not schedule them without systemd) until it
    passes once; the last answer of each in `answers`."""
    while not done.is_set() and not all(healthy.get(s) for s in HEALTH_CHECKED):
        for service in HEALTH_CHECKED:
            if not healthy.get(service):
                checked = podman("healthcheck", "run", f"{PROJECT}_{service}_1")
                healthy[service] = checked.returncode == 0
                answers[service] = (checked.stdout + checked.stderr).strip()[-300:]
        time.sleep(1)


@pytest.mark.skipif(_missing() is not None, reason=_missing() or "")
def test_the_compose_swarm_flies_in_podman_from_an_offline_image_with_the_papers_figures(tmp_path):
    started = time.monotonic()
    built = subprocess.run([sys.executable, "-m", "skyseg_edge", "deploy", "image", "--offline", "--engine",
                            "podman", "--context", str(ROOT)], capture_output=True, text=True, timeout=900)
    assert built.returncode == 0, built.stdout + built.stderr
    build_s = time.monotonic() - started
    certs = ROOT / "deploy" / "certs"  # the compose file mounts it; issued here as its header says
    issued_here = not certs.exists()
    if issued_here:
        from skyseg_edge.certs import issue_swarm
        from skyseg_edge.netns.compose import read_compose

        hosts = {service.name: [str(service.address)] for service in read_compose(COMPOSE_FILES[0]).services}
        issue_swarm(certs, swarm="skyseg", followers=3, hosts=hosts)
        subprocess.run(["chown", "-R", str(IMAGE_UID), str(certs)], check=True)  # the image's user reads its key
    three_frames = tmp_path / "three-frames.yml"
    three_frames.write_text(json.dumps({"services": {"leader": {"command": [
        "leader", "--followers", "3", "--frames", str(FRAMES), "--out", "/results/mission", "--quiet",
        "--no-pictures", "--deadline-ms", str(DEADLINE_MS)]}}}))
    files = [*COMPOSE_FILES, three_frames]
    healthy: dict[str, bool] = {}
    answers: dict[str, str] = {}
    done = threading.Event()
    checker = threading.Thread(target=check_health_while_running, args=(healthy, answers, done), daemon=True)
    try:
        started = time.monotonic()
        checker.start()
        # --no-deps: no `--requires` between the containers, whose start podman 4.3 (Debian 12)
        # sometimes refuses ("depends on container ... not found in input list"); podman-compose
        # starts them in dependency order all the same, and the leader waits for its followers.
        flown = compose(files, "up", "--no-deps", "--exit-code-from", "leader", timeout=600)
        fly_s = time.monotonic() - started
        done.set()
        checker.join()
        assert flown.returncode == 0, flown.stdout[-3000:] + flown.stderr[-3000:]
        volume = podman("volume", "inspect", f"{PROJECT}_results", "--format", "{{.Mountpoint}}").stdout.strip()
        mission = Path(volume) / "mission"
        summary = json.loads((mission / "summary.json").read_text())
        status = json.loads((mission / "status.json").read_text())
    finally:
        done.set()
        down = compose(files, "down", "-v", timeout=300)
        if issued_here:
            shutil.rmtree(certs)
    print(f"build {build_s:.0f} s (podman, offline), fly {fly_s:.0f} s ({FRAMES} frames)")
    assert down.returncode == 0, down.stdout + down.stderr
    assert left_behind() == {"containers": [], "networks": [], "volumes": []}
    assert healthy == {service: True for service in HEALTH_CHECKED}, answers
    assert status["state"] == "done"
    print({key: summary[key] for key in ("frames", "frames_complete", "late_results", "follower_reports",
                                         "followers_unreported", "bytes_per_follower_per_frame")})
    assert summary["frames"] == FRAMES and summary["frames_complete"] == FRAMES
    assert summary["follower_reports"] == ["follower-1", "follower-2", "follower-3"]
    assert summary["followers_unreported"] == []
    assert summary["bytes_per_follower_per_frame"] == {"result": 1_440_000, "bnstats": 142_976, "bnaggregate": 0}
    bnstats = summary["bytes"]["bnstats"]
    assert bnstats["messages"] == 6 * FRAMES and bnstats["data_bytes"] == 6 * FRAMES * 71_488
    assert bnstats["data_bytes"] // bnstats["messages"] == 71_488
    assert summary["bytes"]["result"]["data_bytes"] == 3 * FRAMES * 1_440_000
    assert summary["fused_shape"] == [800, 1200]
