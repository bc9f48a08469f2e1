"""Mutual TLS: a swarm's identities (`skyseg-edge certs`) and a secure swarm that admits no
outsider, with real processes."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import NameOID

from swarm_support import random_weights, skyseg, start, stop_all, wait_for
from skyseg_edge.certs import identity_files, issue_swarm
from skyseg_edge.transport import free_loopback_ports, loopback_endpoint
from skyseg_edge.transport.config import ENV_SECURE

OUTSIDER = str(Path(__file__).with_name("tls_outsider.py"))
INTRUDER = str(Path(__file__).with_name("acl_intruder.py"))


def common_name(path: Path) -> str:
    certificate = x509.load_pem_x509_certificate(path.read_bytes())
    return certificate.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def test_certs_issues_a_ca_and_one_identity_per_node_with_private_keys(tmp_path):
    completed = subprocess.run(skyseg("certs", "--followers", "2", "--out", str(tmp_path),
                                      "--host", "follower-1=10.77.0.21"), capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0, completed.stderr
    for node in ("leader", "follower-1", "follower-2", "router", "replayer"):
        files = identity_files(tmp_path, node)
        assert common_name(files.certificate) == node
        assert stat.S_IMODE(files.private_key.stat().st_mode) == 0o600
        issuer = x509.load_pem_x509_certificate(files.certificate.read_bytes()).issuer
        assert issuer == x509.load_pem_x509_certificate(files.ca_certificate.read_bytes()).subject
    assert stat.S_IMODE((tmp_path / "ca.key").stat().st_mode) == 0o600
    names = x509.load_pem_x509_certificate(identity_files(tmp_path, "follower-1").certificate.read_bytes()) \
        .extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "10.77.0.21" in [str(ip) for ip in names.get_values_for_type(x509.IPAddress)]
    assert not (tmp_path / "follower-3.pem").exists()
    completed = subprocess.run(skyseg("certs", "--followers", "1", "--out", str(tmp_path / "no-replay"),
                                      "--no-replayer"), capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0 and "replayer" not in completed.stdout, completed.stderr
    assert (tmp_path / "no-replay" / "router.pem").exists() and not (tmp_path / "no-replay" / "replayer.pem").exists()


@pytest.mark.slow
def start_secure_followers(tmp_path: Path, followers: int) -> tuple[str, list[str], Path, list]:
    """Random-init checkpoints, the swarm's identities in tmp_path/swarm and its followers
    1..`followers` started over mutual TLS: (the leader's endpoint, the options every node
    takes, the mission folder, the follower processes)."""
    (tmp_path / "weights").mkdir()
    leader_weights, follower_weights = random_weights(tmp_path / "weights")
    issue_swarm(tmp_path / "swarm", swarm="skyseg", followers=followers)
    endpoint = loopback_endpoint(free_loopback_ports(1)[0], "tls")
    common = ["--followers", str(followers), "--secure", str(tmp_path / "swarm"), "--leader-weights",
              str(leader_weights), "--follower-weights", str(follower_weights)]
    out = tmp_path / "mission"
    processes = [start(skyseg("follower", "--id", str(i), "--connect", endpoint, "--listen",
                              loopback_endpoint(0, "tls"), "--report", str(out / f"follower-{i}.json"), *common),
                       tmp_path / f"follower-{i}.log") for i in range(1, followers + 1)]
    return endpoint, common, out, processes


def test_a_secure_swarm_admits_no_outsider_and_tells_it_nothing(tmp_path):
    endpoint, common, out, followers = start_secure_followers(tmp_path, 2)
    issue_swarm(tmp_path / "other", swarm="skyseg", followers=2)  # the same names, another CA
    outsiders = [start([sys.executable, OUTSIDER, "skyseg", endpoint], tmp_path / "plain.log"),
                 start([sys.executable, OUTSIDER, "skyseg", endpoint, str(tmp_path / "other"), "follower-1"],
                       tmp_path / "other-ca.log")]
    leader = start(skyseg("leader", "--frames", "3", "--out", str(out), "--quiet", "--no-pictures",
                          "--listen", endpoint, *common), tmp_path / "leader.log")
    processes = [*followers, *outsiders, leader]
    try:
        for log in ("plain.log", "other-ca.log"):
            wait_for(lambda log=log: "ready" in (tmp_path / log).read_text(), 60, f"the outsider of {log}")
        assert leader.wait(timeout=300) == 0, (tmp_path / "leader.log").read_text()[-3000:]
        for process in (*followers, *outsiders):
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=20)
    finally:
        stop_all(processes)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_complete"] == 3 and summary["config"]["secure"] is True
    assert summary["bytes_per_follower_per_frame"]["result"] == 1_440_000, "the paper's bytes, under TLS too"
    assert summary["malformed"] == {} and summary["rejected"] == {}, "no outsider's message got in"
    assert summary["zenoh_refused"]["handshakes"] >= 2, "both outsiders' handshakes were refused, and counted"
    assert summary["zenoh_refused"]["denied"] == {}, "no member broke its row"
    for i in (1, 2):
        report = json.loads((out / f"follower-{i}.json").read_text())
        assert report["malformed"] == {} and report["frames"] == 3
        assert report["sent"]["by_type"]["bnstats"]["data_bytes"] == 3 * 71_488
    for log in ("plain.log", "other-ca.log"):
        assert "received 0" in (tmp_path / log).read_text(), f"the outsider of {log} heard the swarm"


@pytest.mark.slow
def test_a_members_certificate_grants_only_its_own_keys(tmp_path):
    """Follower 2's certificate in a compromised process (its own session enforces nothing):
    its puts on result/3, result/1, patch/* and other followers' BN-stat keys and its tokens
    for the leader, follower 3 and follower 4 never reach a node, and it hears no patch
    request, result or BN statistics, while the swarm flies with the paper's bytes."""
    endpoint, common, out, followers = start_secure_followers(tmp_path, 3)
    intruder = start([sys.executable, INTRUDER, "skyseg", endpoint, str(tmp_path / "swarm"), "follower-2"],
                     tmp_path / "intruder.log")
    leader = start(skyseg("leader", "--frames", "3", "--out", str(out), "--quiet", "--no-pictures",
                          "--listen", endpoint, *common), tmp_path / "leader.log")
    processes = [*followers, intruder, leader]
    try:
        wait_for(lambda: "ready" in (tmp_path / "intruder.log").read_text(), 60, "the intruder")
        assert leader.wait(timeout=300) == 0, (tmp_path / "leader.log").read_text()[-3000:]
        for process in (*followers, intruder):
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=20)
    finally:
        stop_all(processes)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_complete"] == 3 and summary["config"]["secure"] is True
    assert summary["bytes_per_follower_per_frame"]["result"] == 1_440_000
    assert summary["malformed"] == {} and summary["rejected"] == {}, "a forged result or token reached the leader"
    denied = summary["zenoh_refused"]["denied"]
    assert denied.get("Put (ingress)", 0) > 0 and denied.get("Liveliness Token (ingress)", 0) > 0, denied
    assert set(summary["zenoh_refused"]["denied_by"]) == {"follower-2"}, summary["zenoh_refused"]
    for i in (1, 2, 3):
        report = json.loads((out / f"follower-{i}.json").read_text())
        assert report["malformed"] == {} and report["frames"] == 3, f"follower {i} took a forged message"
        assert report["sent"]["by_type"]["bnstats"]["data_bytes"] == 3 * 2 * 71_488
    said = (tmp_path / "intruder.log").read_text()
    assert "received 0 []" in said, f"the intruder heard what its certificate may not read: {said}"
    assert "skyseg/alive/follower/1" in said, f"the intruder was not in the swarm at all: {said}"


def test_the_printed_summary_says_how_the_links_were_secured_and_what_the_nodes_refused():
    from skyseg_edge.nodes.swarm import _security_line

    secure = {"config": {"secure": True}, "malformed": {}, "rejected": {},
              "zenoh_refused": {"denied": {"Put (ingress)": 7, "Declare Subscriber (ingress)": 2}, "handshakes": 3}}
    assert _security_line(secure) == ("links mutual TLS + access list by identity  messages the nodes refused 0  "
                                      "denied by the access list 9  TLS handshakes refused 3")
    insecure = {"config": {"secure": False}, "malformed": {"result": 3}, "rejected": {"bnstats": {"stale": 2}}}
    assert _security_line(insecure) == "links plain TCP, no authentication (--insecure)  messages the nodes refused 5"


@pytest.mark.slow
def test_an_insecure_swarm_ignores_an_identity_folder_in_the_shell(tmp_path):
    """`skyseg-edge swarm` decides its children's security itself: SKYSEG_ZENOH_SECURE left in
    the shell neither breaks `--insecure` (its plain endpoints) nor makes it secure."""
    leader_weights, follower_weights = random_weights(tmp_path)
    out = tmp_path / "mission"
    completed = subprocess.run(
        skyseg("swarm", "--insecure", "--followers", "1", "--frames", "1", "--out", str(out), "--quiet",
               "--no-pictures", "--leader-weights", str(leader_weights), "--follower-weights", str(follower_weights)),
        capture_output=True, text=True, timeout=240, env={**os.environ, ENV_SECURE: str(tmp_path / "elsewhere")})
    assert completed.returncode == 0, completed.stdout + completed.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_complete"] == 1 and summary["config"]["secure"] is False
    assert "links plain TCP, no authentication (--insecure)" in completed.stdout
