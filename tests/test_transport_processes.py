"""Transports in separate processes on loopback: large messages, gossip, liveliness, signals.

Children run tests/transport_peer.py through subprocess (fork + exec: no session is ever
inherited) and are always stopped in a `finally`. Every wait has a timeout.
"""

from __future__ import annotations

import dataclasses
import json
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from skyseg_edge.protocol import PAPER_BN_CHANNELS
from skyseg_edge.transport import (
    LivelinessEvent,
    Received,
    Transport,
    ZenohSettings,
    free_loopback_ports,
    loopback_endpoint,
)

PEER_SCRIPT = Path(__file__).with_name("transport_peer.py")
SWARM = "skyseg-test"  # as in transport_peer.py
START_TIMEOUT_S = 15.0
LIVELINESS_TIMEOUT_S = 5.0
SHUTDOWN_TIMEOUT_S = 5.0


class Peer:
    """A child process running transport_peer.py; its output lines are read on a thread."""

    def __init__(self, *args: object) -> None:
        self.process = subprocess.Popen(
            [sys.executable, str(PEER_SCRIPT), *map(str, args)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.output: list[str] = []
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.output.append(line)
            self._lines.put(line.rstrip("\n"))

    def expect(self, word: str, timeout_s: float = START_TIMEOUT_S) -> str:
        """The rest of the first output line starting with `word`."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._lines.get(timeout=left)
            except queue.Empty:
                break
            if line.split(" ", 1)[0] == word:
                return line[len(word) :].strip()
        raise AssertionError(f"no {word!r} within {timeout_s} s; output: {''.join(self.output)!r}")

    def stop(self) -> None:
        """Close stdin, terminate, and kill if it does not exit."""
        if self.process.poll() is None:
            self.process.stdin.close()
            self.process.terminate()
            try:
                self.process.wait(SHUTDOWN_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(SHUTDOWN_TIMEOUT_S)


@pytest.fixture
def peers():
    """Start peers with `peers(*args)`; all are stopped at the end of the test."""
    started: list[Peer] = []

    def start(*args: object) -> Peer:
        started.append(Peer(*args))
        return started[-1]

    try:
        yield start
    finally:
        for peer in started:
            peer.stop()


def settings(listen: int, *connect: int) -> ZenohSettings:
    return ZenohSettings(listen=[loopback_endpoint(listen)], connect=[loopback_endpoint(p) for p in connect])


def take(inbox: queue.Queue, kind: type, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        try:
            item = inbox.get(timeout=left)
        except queue.Empty:
            break
        if isinstance(item, kind):
            return item
    raise AssertionError(f"no {kind.__name__} within {timeout_s} s")


@pytest.mark.slow
def test_twenty_results_and_bnstats_arrive_complete_with_exact_counters(peers):
    count = 20
    leader_port, follower_port, sender_port = free_loopback_ports(3)
    results_inbox: queue.Queue = queue.Queue()
    stats_inbox: queue.Queue = queue.Queue()
    with (
        Transport(settings(leader_port), swarm=SWARM, role="leader", node_id=0) as leader,
        Transport(settings(follower_port, leader_port), swarm=SWARM, role="follower", node_id=1) as follower,
    ):
        leader.subscribe_results(results_inbox)
        follower.subscribe_bnstats(stats_inbox)
        sender = peers(
            "send", "--id", 2, "--listen", sender_port, "--connect", leader_port, follower_port,
            "--to", 1, "--results", count, "--bnstats", count, "--hw", "400,600",
            "--channels", PAPER_BN_CHANNELS,
        )  # fmt: skip
        results = [leader.decode(take(results_inbox, Received, 30.0), num_classes=23) for _ in range(count)]
        stats = [
            follower.decode(take(stats_inbox, Received, 30.0), bn_channels=PAPER_BN_CHANNELS)
            for _ in range(count)
        ]
        sent = json.loads(sender.expect("SENT"))["sent"]
        at_leader, at_follower = leader.counters.snapshot(), follower.counters.snapshot()

    assert sorted(e.message.frame_id for e in results) == list(range(count))
    assert sorted(e.message.frame_id for e in stats) == list(range(count))
    assert all(e.envelope.data_bytes == 1_440_000 for e in results)
    assert all(e.envelope.data_bytes == 71_488 for e in stats)
    received = {
        part: at_leader["received"][part] | at_follower["received"][part] for part in ("by_type", "by_link")
    }
    assert received["by_type"]["result"] == sent["by_type"]["result"]
    assert received["by_type"]["result"]["data_bytes"] == count * 1_440_000
    assert received["by_type"]["bnstats"] == sent["by_type"]["bnstats"]
    assert received["by_type"]["bnstats"]["data_bytes"] == count * 71_488
    assert received["by_link"] == sent["by_link"]
    assert set(sent["by_link"]) == {"follower-2->leader", "follower-2->follower-1"}
    for frame, tallies in sent["by_frame"].items():
        assert at_leader["received"]["by_frame"][frame]["result"] == tallies["result"]
        assert at_follower["received"]["by_frame"][frame]["bnstats"] == tallies["bnstats"]
    for snapshot in (at_leader, at_follower):
        assert snapshot["malformed"] == {} and snapshot["dropped"] == {}
    assert results_inbox.empty() and stats_inbox.empty()


@pytest.mark.slow
def test_peers_connected_only_to_a_third_find_each_other_by_gossip(peers):
    port_a, port_b, port_c = free_loopback_ports(3)
    hub = peers("idle", "--id", 9, "--listen", port_c)
    hub.expect("READY")
    inbox: queue.Queue = queue.Queue()
    with Transport(settings(port_b, port_c), swarm=SWARM, role="leader", node_id=0) as leader:
        leader.subscribe_results(inbox)
        sender = peers("send", "--id", 5, "--listen", port_a, "--connect", port_c, "--results", 1, "--hw", "4,6")
        delivery = leader.decode(take(inbox, Received, 20.0))
        sender.expect("SENT")
    assert delivery is not None
    envelope = delivery.envelope
    assert envelope.sender == "follower-5"
    assert envelope.message.follower_id == 5


@pytest.mark.slow
def test_without_gossip_the_hub_does_not_relay_between_its_peers(peers):
    port_a, port_b, port_c = free_loopback_ports(3)
    hub = peers("idle", "--id", 9, "--listen", port_c, "--gossip", "off")
    hub.expect("READY")
    no_gossip = dataclasses.replace(settings(port_b, port_c), gossip=False)
    with Transport(no_gossip, swarm=SWARM, role="leader", node_id=0) as leader:
        leader.subscribe_results(queue.Queue())
        sender = peers(
            "send", "--id", 5, "--listen", port_a, "--connect", port_c, "--results", 1, "--hw", "4,6",
            "--gossip", "off", "--wait-s", 2,
        )  # fmt: skip
        assert sender.expect("NO-SUBSCRIBER") == f"{SWARM}/result/5"


@pytest.mark.slow
def test_a_killed_follower_is_noticed_as_left_and_its_restart_as_joined(peers):
    observer_port, follower_port = free_loopback_ports(2)
    inbox: queue.Queue = queue.Queue()
    with Transport(settings(observer_port), swarm=SWARM, role="leader", node_id=0) as leader:
        leader.subscribe_liveliness(inbox)
        leader.announce()

        follower = peers("idle", "--id", 3, "--listen", follower_port, "--connect", observer_port)
        joined = take(inbox, LivelinessEvent, START_TIMEOUT_S)
        assert (joined.role, joined.node_id, joined.joined) == ("follower", 3, True)
        assert leader.alive_followers() == {3}

        follower.process.send_signal(signal.SIGKILL)
        killed_ns = time.time_ns()
        left = take(inbox, LivelinessEvent, LIVELINESS_TIMEOUT_S)
        assert (left.node_id, left.joined) == (3, False)
        print(f"left noticed {(left.wall_ns - killed_ns) / 1e6:.1f} ms after SIGKILL")
        assert leader.alive_followers() == set()

        peers("idle", "--id", 3, "--listen", follower_port, "--connect", observer_port)
        rejoined = take(inbox, LivelinessEvent, START_TIMEOUT_S)
        assert (rejoined.node_id, rejoined.joined) == (3, True)
        assert leader.alive_followers() == {3}


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_closes_the_session_and_exits_zero(peers, signum):
    observer_port, follower_port = free_loopback_ports(2)
    inbox: queue.Queue = queue.Queue()
    with Transport(settings(observer_port), swarm=SWARM, role="leader", node_id=0) as leader:
        leader.subscribe_liveliness(inbox)
        follower = peers("idle", "--id", 4, "--listen", follower_port, "--connect", observer_port)
        follower.expect("READY")
        assert take(inbox, LivelinessEvent, START_TIMEOUT_S).joined

        started = time.monotonic()
        follower.process.send_signal(signum)
        assert follower.process.wait(SHUTDOWN_TIMEOUT_S) == 0
        print(f"{signal.Signals(signum).name}: closed and exited in {(time.monotonic() - started) * 1000:.0f} ms")
        follower.expect("CLOSED", timeout_s=1.0)
        assert not take(inbox, LivelinessEvent, LIVELINESS_TIMEOUT_S).joined



@pytest.mark.slow
def test_a_holder_whose_host_vanished_is_waited_out_until_the_leader_drops_it(peers):
    """A SIGSTOPped holder of follower 3 stands for a vanished host: the newcomer, connected to
    the leader only, cannot reach it, so it learns of it from the leader's members answer,
    warns, and flies once the leader drops the holder at the end of its lease (10 s)."""
    leader_port, holder_port, newcomer_port = free_loopback_ports(3)
    inbox: queue.Queue = queue.Queue()
    with Transport(settings(leader_port), swarm=SWARM, role="leader", node_id=0) as leader:
        leader.subscribe_liveliness(inbox)
        leader.announce()
        holder = peers("idle", "--id", 3, "--listen", holder_port, "--connect", leader_port)
        holder.expect("READY")
        assert take(inbox, LivelinessEvent, START_TIMEOUT_S).joined
        holder.process.send_signal(signal.SIGSTOP)
        try:
            stopped = time.monotonic()
            newcomer = peers("idle", "--id", 3, "--listen", newcomer_port, "--connect", leader_port,
                             "--claim-s", 0.75)
            newcomer.expect("READY", timeout_s=30)
            flew_after_s = time.monotonic() - stopped
            output = "".join(newcomer.output)
            assert "the leader still sees another holder of this id" in output
            assert "the leader dropped the unreachable holder" in output
            left = take(inbox, LivelinessEvent, 1.0)
            assert (left.node_id, left.joined) == (3, False), "the leader dropped the vanished holder"
            assert take(inbox, LivelinessEvent, START_TIMEOUT_S).joined, "and saw the newcomer join"
            print(f"the newcomer flew {flew_after_s:.1f} s after the holder stopped")
            assert 5 < flew_after_s < 25, "it waited for the lease (10 s), not for ever"
        finally:
            holder.process.send_signal(signal.SIGCONT)


@pytest.mark.slow
def test_a_holder_the_leader_sees_but_the_newcomer_does_not_is_refused_after_the_lease(peers):
    """A members answer that keeps naming the id (here: a live holder connected to the leader
    with gossip off, so the newcomer never reaches it) is refused once 1.5 leases have passed."""
    leader_port, holder_port, newcomer_port = free_loopback_ports(3)
    with Transport(settings(leader_port), swarm=SWARM, role="leader", node_id=0) as leader:
        leader.announce()
        holder = peers("idle", "--id", 3, "--listen", holder_port, "--connect", leader_port, "--gossip", "off")
        holder.expect("READY")
        newcomer = peers("idle", "--id", 3, "--listen", newcomer_port, "--connect", leader_port,
                         "--gossip", "off", "--claim-s", 0.75)
        why = newcomer.expect("TAKEN", timeout_s=40)
        assert "past its Zenoh lease" in why
        assert newcomer.process.wait(SHUTDOWN_TIMEOUT_S) == 3
        assert holder.process.poll() is None
