"""`skyseg-edge router` on loopback: peers that only know the router find each other through it."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from skyseg_edge.certs import identity_files, issue_swarm
from skyseg_edge.cli import build_parser
from skyseg_edge.commands.router import router_settings
from skyseg_edge.transport import LivelinessEvent, Transport, ZenohSettings, free_loopback_ports, keys, loopback_endpoint
from skyseg_edge.transport.access import access_control
from skyseg_edge.transport.config import ENV_SECURE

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


def test_a_secure_router_holds_a_member_to_its_row_on_the_routed_path(tmp_path):
    """The stand-in with its identity from SKYSEG_ZENOH_SECURE and the access list in its file:
    a client holding follower 2's certificate (it enforces nothing itself) reaches the leader
    only through the router, which passes its result/2 and its own token and drops its result/3
    and the token of follower 3."""
    issue_swarm(tmp_path / "certs", swarm=SWARM, followers=3)
    endpoint = loopback_endpoint(free_loopback_ports(1)[0], "tls")
    config = tmp_path / "router.json5"
    config.write_text(json.dumps({"listen": {"endpoints": [endpoint]}, "access_control": access_control(SWARM, 3),
                                  "scouting": {"multicast": {"enabled": False}},
                                  "transport": {"shared_memory": {"enabled": False}}}))
    router = subprocess.Popen([sys.executable, "-m", "skyseg_edge", "router", "-c", str(config)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env={**os.environ, ENV_SECURE: str(tmp_path / "certs")})
    try:
        line = router.stdout.readline()
        assert line.startswith("ready") and endpoint in line, line + router.stdout.read()
        leader_settings = ZenohSettings(listen=[loopback_endpoint(0, "tls")], connect=[endpoint],
                                        tls=identity_files(tmp_path / "certs", "leader"),
                                        access_control=access_control(SWARM, 3))
        intruder_settings = ZenohSettings(mode="client", connect=[endpoint],
                                          tls=identity_files(tmp_path / "certs", "follower-2"))
        results: queue.Queue = queue.Queue()
        alive: queue.Queue = queue.Queue()
        with Transport(leader_settings, swarm=SWARM, role="leader", node_id=0, followers=3) as leader:
            leader.subscribe_results(results)
            leader.subscribe_liveliness(alive)
            intruder = zenoh.open(intruder_settings.to_zenoh_config())
            try:
                tokens = [intruder.liveliness().declare_token(keys.alive_key(SWARM, "follower", i)) for i in (2, 3)]
                joined(alive, "follower", 2)
                for _ in range(20):
                    for follower_id in (2, 3):
                        intruder.put(keys.result_key(SWARM, follower_id), b"x")
                    time.sleep(0.05)
                time.sleep(1)
                for token in tokens:
                    token.undeclare()
            finally:
                intruder.close()
        got = []
        while not results.empty():
            got.append(results.get().key)
        events = []
        while not alive.empty():
            event = alive.get()
            events.append((event.role, event.node_id))
    finally:
        router.kill()
        router.wait()
    assert keys.result_key(SWARM, 2) in got, "the routed path carried nothing: the test proves nothing"
    assert keys.result_key(SWARM, 3) not in got
    assert ("follower", 3) not in events
