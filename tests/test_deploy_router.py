"""`skyseg-edge router` on loopback: peers that only know the router find each other through it."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import time

import pytest

from skyseg_edge.cli import build_parser
from skyseg_edge.commands.router import router_settings
from skyseg_edge.transport import LivelinessEvent, Transport, ZenohSettings, free_loopback_ports, loopback_endpoint

SWARM = "skyseg-router-test"
TIMEOUT_S = 15.0


@pytest.fixture
def router_process():
    endpoint = loopback_endpoint(free_loopback_ports(1)[0])
    process = subprocess.Popen([sys.executable, "-m", "skyseg_edge", "router", "--listen", endpoint,
                                "--no-multicast-scouting"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = process.stdout.readline()
        assert line.startswith("ready") and endpoint in line, line + process.stdout.read()
        yield process, endpoint
    finally:
        if process.poll() is None:
            process.kill()
        process.wait()


def joined(inbox: queue.Queue, role: str, node_id: int) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        try:
            event = inbox.get(timeout=0.1)
        except queue.Empty:
            continue
        if isinstance(event, LivelinessEvent) and event.joined and (event.role, event.node_id) == (role, node_id):
            return
    raise AssertionError(f"{role} {node_id} never joined")


def test_peers_that_only_know_the_router_see_each_other_and_the_router_stops_on_sigterm(router_process):
    process, endpoint = router_process
    settings = ZenohSettings(listen=[loopback_endpoint(0)], connect=[endpoint])
    with (
        Transport(settings, swarm=SWARM, role="leader", node_id=0) as leader,
        Transport(settings, swarm=SWARM, role="follower", node_id=1) as follower,
    ):
        inbox: queue.Queue = queue.Queue()
        leader.subscribe_liveliness(inbox)
        follower.announce()
        joined(inbox, "follower", 1)
    started = time.monotonic()
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=5) == 0
    assert time.monotonic() - started < 5


def test_router_settings_force_router_mode_and_take_zenohds_options(tmp_path):
    config = tmp_path / "router.json5"
    config.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7447"] } }')
    args = build_parser().parse_args(["router", "-c", str(config), "-e", "tcp/127.0.0.1:7448"])
    settings = router_settings(args)
    assert settings.mode == "router" and settings.connect == ("tcp/127.0.0.1:7448",) and settings.listen is None
    assert settings.to_zenoh_config().get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'


def test_router_reports_a_bad_config_file(tmp_path):
    completed = subprocess.run([sys.executable, "-m", "skyseg_edge", "router", "-c", str(tmp_path / "none.json5")],
                               capture_output=True, text=True, timeout=30)
    assert completed.returncode == 1 and "cannot read Zenoh config file" in completed.stderr
