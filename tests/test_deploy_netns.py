"""deploy/docker-compose.yml run by the namespace runner: a router, a leader and three followers,
each in its own network namespace on one bridge (root and iproute2; skipped otherwise), every
link mutual TLS with identities issued for the test (a copy of deploy/ with its own certs/).

Every test removes what it made: the runner tears down on exit, and each test's `finally` runs
`deploy netns down` for its run folder and checks that no namespace of the run is left.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from skyseg_edge.certs import issue_swarm
from skyseg_edge.cli import build_parser
from skyseg_edge.netns import runner
from skyseg_edge.netns.compose import read_compose
from skyseg_edge.netns.namespaces import (
    add_namespace,
    add_veth_pair,
    configure_interface,
    list_namespaces,
    netns_unavailable_reason,
    remove_namespaces,
    run_ip,
)
from skyseg_edge.netns.network import Member, SwarmNetwork
from swarm_support import TEST_FRAMES, processes_mentioning, random_weights, skyseg, wait_for

pytestmark = [pytest.mark.netns, pytest.mark.slow]

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "deploy" / "docker-compose.yml"
#: The issue's bound for kernel against application bytes on a data-carrying link.
TOLERANCE = 0.05
MISSION_TIMEOUT_S = 240
OUTSIDER = str(Path(__file__).with_name("tls_outsider.py"))


@pytest.fixture(scope="module", autouse=True)
def needs_namespaces():
    reason = netns_unavailable_reason("the namespace runner")
    if reason:
        pytest.skip(reason)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return random_weights(tmp_path_factory.mktemp("weights"))


@pytest.fixture(scope="module")
def compose_file(tmp_path_factory) -> Path:
    """A copy of deploy/ (compose file, mission file and Zenoh files) with the swarm's identities in its
    certs/, each naming its service's compose address, as the compose file's header says."""
    deploy = tmp_path_factory.mktemp("deploy")
    shutil.copy(COMPOSE, deploy / COMPOSE.name)
    shutil.copy(COMPOSE.parent / "mission.toml", deploy / "mission.toml")
    shutil.copytree(COMPOSE.parent / "zenoh", deploy / "zenoh")
    hosts = {service.name: [str(service.address)] for service in read_compose(COMPOSE).services}
    issue_swarm(deploy / "certs", swarm="skyseg", followers=3, hosts=hosts)
    return deploy / COMPOSE.name


def weight_args(weights) -> list[str]:
    leader, follower = weights
    return ["--extra-args", f"leader=--leader-weights {leader}",
            "--extra-args", f"follower-*=--follower-weights {follower}"]


def run_state(run_dir: Path) -> dict:
    """The run folder's state.json ({} when there is none)."""
    try:
        return json.loads((run_dir / runner.STATE_FILE).read_text())
    except (FileNotFoundError, ValueError):
        return {}


def down_and_check_clean(run_dir: Path, prefix: str | None) -> None:
    """`deploy netns down` for `run_dir`; no namespace of `prefix` and no process of the run left."""
    subprocess.run(skyseg("deploy", "netns", "down", "--run-dir", str(run_dir)), capture_output=True, timeout=60)
    if prefix:
        assert list_namespaces(f"{prefix}-") == []
    assert not (run_dir / runner.STATE_FILE).exists()
    assert not processes_mentioning(str(run_dir))


@pytest.fixture(scope="module")
def mission(tmp_path_factory, weights, compose_file):
    """One mission of the compose swarm, in the foreground: `up` returns when the leader is done."""
    run_dir = tmp_path_factory.mktemp("netns-mission")
    completed = None
    try:
        completed = subprocess.run(
            skyseg("deploy", "netns", "up", "-f", str(compose_file), "--run-dir", str(run_dir), *weight_args(weights),
                   "--extra-args", f"leader=--frames {TEST_FRAMES} --no-pictures"),
            capture_output=True, text=True, timeout=MISSION_TIMEOUT_S,
        )
    finally:
        prefix = run_state(run_dir).get("prefix")  # still there only if `up` did not tear down
        if completed is not None and (removed := re.search(r"removed namespaces (\S+)-\*", completed.stdout)):
            prefix = removed.group(1)
        down_and_check_clean(run_dir, prefix)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    assert len(re.findall(r"^started ", completed.stdout, re.M)) == 5
    links = {row["service"]: row for row in json.loads((run_dir / runner.TRAFFIC_FILE).read_text())}
    return run_dir, completed.stdout, links, prefix


def test_the_compose_swarm_flies_its_frames_in_namespaces(mission):
    run_dir, stdout, _, prefix = mission
    results = run_dir / "volumes" / "results" / "mission"
    summary = json.loads((results / "summary.json").read_text())
    assert summary["frames"] == TEST_FRAMES and summary["frames_complete"] == TEST_FRAMES
    assert summary["config"]["secure"] is True
    assert summary["bytes"]["result"]["data_bytes"] == 3 * TEST_FRAMES * 1_440_000
    # The leader's own summary has the BN statistics that went follower to follower: it asked
    # the followers for their counters at the end of the mission.
    assert summary["follower_reports"] == ["follower-1", "follower-2", "follower-3"]
    assert summary["bytes_per_follower_per_frame"] == {"result": 1_440_000, "bnstats": 142_976, "bnaggregate": 0}
    bnstats = summary["bytes"]["bnstats"]
    assert bnstats["messages"] == 6 * TEST_FRAMES and bnstats["data_bytes"] == 6 * TEST_FRAMES * 71_488
    assert json.loads((results / "status.json").read_text())["state"] == "done"
    for follower_id in (1, 2, 3):
        report = json.loads((results / f"follower-{follower_id}.json").read_text())
        assert report["frames"] == TEST_FRAMES
        assert report["sent"]["by_type"]["bnstats"]["data_bytes"] == 2 * TEST_FRAMES * 71_488
    assert "ready" in (run_dir / "logs" / "router.log").read_text()
    assert f"removed namespaces {prefix}-*" in stdout
    assert list_namespaces(f"{prefix}-") == []


def test_the_leader_link_agrees_with_the_leaders_counters(mission):
    _, stdout, links, _ = mission
    leader = links["leader"]
    assert leader["carries_data"]
    assert 0 <= leader["overhead"] <= TOLERANCE, stdout


def test_no_data_passes_through_the_router(mission):
    """The router forwards nothing: results and BN statistics go UAV to UAV."""
    _, stdout, links, _ = mission
    data_bytes = sum(row["payload_bytes"] for row in links.values() if row["carries_data"])
    assert links["router"]["kernel"]["tx_bytes"] < 0.01 * data_bytes, stdout


def test_follower_links_agree_with_the_followers_counters(mission):
    _, stdout, links, _ = mission
    data_bytes = sum(row["payload_bytes"] for row in links.values() if row["carries_data"])
    assert links["router"]["kernel"]["rx_bytes"] < 0.01 * data_bytes, stdout
    for service in ("follower-1", "follower-2", "follower-3"):
        assert links[service]["carries_data"]
        assert 0 <= links[service]["overhead"] <= TOLERANCE, stdout


def test_detached_up_then_down_removes_everything(tmp_path, weights, compose_file):
    prefix = None
    try:
        completed = subprocess.run(skyseg("deploy", "netns", "up", "-f", str(compose_file), "--detach",
                                          "--run-dir", str(tmp_path),
                                          *weight_args(weights)), capture_output=True, text=True, timeout=60)
        assert completed.returncode == 0, completed.stdout + completed.stderr
        prefix = run_state(tmp_path)["prefix"]
        assert len(list_namespaces(f"{prefix}-")) == 6  # the bridge's and five services'
        assert len(processes_mentioning(str(tmp_path))) == 4  # the nodes (the router's command names no path)
        down = subprocess.run(skyseg("deploy", "netns", "down", "--run-dir", str(tmp_path)),
                              capture_output=True, text=True, timeout=60)
        assert down.returncode == 0, down.stdout + down.stderr
        assert f"removed namespaces {prefix}-*" in down.stdout
    finally:
        down_and_check_clean(tmp_path, prefix)
    again = subprocess.run(skyseg("deploy", "netns", "down", "--run-dir", str(tmp_path)),
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 0 and "nothing is up" in again.stdout


def test_ctrl_c_on_up_tears_everything_down(tmp_path, weights, compose_file):
    process = subprocess.Popen(skyseg("deploy", "netns", "up", "-f", str(compose_file), "--run-dir", str(tmp_path),
                                      *weight_args(weights)),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    prefix = None
    try:
        wait_for(lambda: len(run_state(tmp_path).get("pids", {})) == 5, 60, "five services started")
        prefix = run_state(tmp_path)["prefix"]
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=60)
        assert process.returncode == 130, output
        assert "interrupted: tearing down" in output
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        down_and_check_clean(tmp_path, prefix)


def test_a_second_up_in_the_same_run_folder_is_refused(tmp_path):
    (tmp_path / runner.STATE_FILE).write_text("{}")
    with pytest.raises(runner.DeployError, match="holds a deployment that is up"):
        runner.up(COMPOSE, tmp_path, build_parser(), log=lambda _line: None)


def test_a_missing_certificate_folder_is_reported_before_anything_is_made(tmp_path):
    (tmp_path / "deploy").mkdir()
    shutil.copy(COMPOSE, tmp_path / "deploy" / COMPOSE.name)
    shutil.copy(COMPOSE.parent / "mission.toml", tmp_path / "deploy" / "mission.toml")
    shutil.copytree(COMPOSE.parent / "zenoh", tmp_path / "deploy" / "zenoh")
    completed = subprocess.run(skyseg("deploy", "netns", "up", "-f", str(tmp_path / "deploy" / COMPOSE.name),
                                      "--run-dir", str(tmp_path / "run")), capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2
    assert f"the bind mount source {tmp_path / 'deploy' / 'certs'} does not exist" in completed.stderr
    assert "skyseg-edge certs" in completed.stderr
    assert not (tmp_path / "run" / runner.STATE_FILE).exists()


def test_a_namespace_without_a_certificate_gets_nothing(tmp_path, weights, compose_file, tmp_path_factory):
    """An extra namespace on the swarm's bridge reaches every node's port, but over plain TCP or
    with another CA's certificate it delivers nothing to the swarm and hears nothing of it."""
    other = tmp_path_factory.mktemp("other-ca")
    issue_swarm(other, swarm="skyseg", followers=3, hosts={"follower-1": ["10.77.0.99"]})
    run_dir = tmp_path / "run"
    prefix = None
    outsiders: list[subprocess.Popen] = []
    extra = None
    try:
        completed = subprocess.run(skyseg("deploy", "netns", "up", "-f", str(compose_file), "--detach",
                                          "--run-dir", str(run_dir), *weight_args(weights),
                                          "--extra-args", f"leader=--frames {TEST_FRAMES} --no-pictures"),
                                   capture_output=True, text=True, timeout=60)
        assert completed.returncode == 0, completed.stdout + completed.stderr
        prefix = run_state(run_dir)["prefix"]
        extra = f"{prefix}-outsider"
        add_namespace(extra)
        add_veth_pair(extra, "eth0", f"{prefix}-net", "outsider")
        run_ip("-n", f"{prefix}-net", "link", "set", "outsider", "master", "br0", "up")
        configure_interface(extra, "eth0", "10.77.0.99/24")
        # The network lets it in (once the leader listens, it accepts the TCP connection): only TLS stops it.
        probe = ("import socket, time\nfor _ in range(600):\n    try: socket.create_connection(('10.77.0.11', 7447), 5)\n"
                 "    except OSError: time.sleep(0.2); continue\n    print('reached'); break")
        reached = subprocess.run(["ip", "netns", "exec", extra, sys.executable, "-c", probe],
                                 capture_output=True, text=True, timeout=150)
        assert reached.stdout.strip() == "reached", reached.stderr
        for name, identity in (("plain", []), ("other-ca", [str(other), "follower-1"])):
            log = open(tmp_path / f"{name}.log", "w")
            outsiders.append(subprocess.Popen(
                ["ip", "netns", "exec", extra, sys.executable, OUTSIDER, "skyseg", "tls/10.77.0.11:7447", *identity],
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        summary = run_dir / "volumes" / "results" / "mission" / "summary.json"
        wait_for(summary.exists, MISSION_TIMEOUT_S, "the mission's summary")
        for process in outsiders:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=30)
    finally:
        for process in outsiders:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
        if extra:
            remove_namespaces([extra])
        down_and_check_clean(run_dir, prefix)
    summary = json.loads(summary.read_text())
    assert summary["frames_complete"] == TEST_FRAMES and summary["config"]["secure"] is True
    assert summary["malformed"] == {} and summary["rejected"] == {}, "an outsider's message got in"
    for name in ("plain", "other-ca"):
        said = (tmp_path / f"{name}.log").read_text()
        assert "ready" in said and "received 0" in said, f"the {name} outsider heard the swarm: {said}"


def test_a_bad_compose_file_is_reported_before_anything_is_made(tmp_path):
    bad = tmp_path / "compose.yml"
    leader = '"--out", "/results/mission", "--quiet"]'
    assert leader in COMPOSE.read_text()
    bad.write_text(COMPOSE.read_text().replace(leader, leader[:-1] + ', "--frames", "twenty"]'))
    shutil.copy(COMPOSE.parent / "mission.toml", tmp_path / "mission.toml")
    completed = subprocess.run(skyseg("deploy", "netns", "up", "-f", str(bad), "--run-dir", str(tmp_path / "run")),
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2
    assert "service leader: command" in completed.stderr
    assert "--frames: expected a positive integer, got 'twenty'" in completed.stderr
    assert not (tmp_path / "run").exists()


def test_network_setup_failure_removes_the_namespaces_it_made():
    prefix = f"skd-test{time.monotonic_ns() % 10**6}"
    network = SwarmNetwork(prefix, [Member("a", "10.77.0.2/24"), Member("b", "10.77.0.300/24")])
    with pytest.raises(RuntimeError, match="addr add 10.77.0.300/24"):
        network.create()
    assert list_namespaces(f"{prefix}-") == []


def test_shaped_links_get_tbf_in_both_directions():
    prefix = f"skd-test{time.monotonic_ns() % 10**6}"
    network = SwarmNetwork(prefix, [Member("a", "10.77.0.2/24", rate_bit_s=24_000_000), Member("b", "10.77.0.3/24")])
    try:
        network.create()

        def qdisc(namespace: str, device: str) -> str:
            return subprocess.run(["ip", "netns", "exec", namespace, "tc", "qdisc", "show", "dev", device],
                                  capture_output=True, text=True, check=True).stdout

        assert "tbf" in qdisc(network.namespace("a"), "eth0") and "rate 24Mbit" in qdisc(network.namespace("a"), "eth0")
        assert "rate 24Mbit" in qdisc(network.network_namespace, "port0")
        assert "tbf" not in qdisc(network.namespace("b"), "eth0")
        # A TCP connection to a closed port of b: refused means b's kernel answered across the bridge.
        probe = ("import socket\ntry: socket.create_connection(('10.77.0.3', 9), 2)\n"
                 "except ConnectionRefusedError: print('refused')")
        answered = subprocess.run(["ip", "netns", "exec", network.namespace("a"), sys.executable, "-c", probe],
                                  capture_output=True, text=True, timeout=30)
        assert answered.stdout.strip() == "refused", answered.stdout + answered.stderr
        counters = network.counters()
        assert counters["a"].tx_packets >= 1 and counters["b"].rx_packets >= 1
    finally:
        network.remove()
    assert list_namespaces(f"{prefix}-") == []
