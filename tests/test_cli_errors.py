"""How the command line answers mistakes: one line, the right exit code, no traceback (without -v).

- A bad option value ends the command before anything loads: one `error:` line naming the
  option and what it allows, exit code 2. Every case runs with a corrupt checkpoint as both
  weights, so a command that loaded a model before it checked its options would end with the
  checkpoint's error and exit code 1 instead.
- A failure at run time (a checkpoint that cannot be read, a port in use, a configuration Zenoh
  refuses) is one `error:` line and exit code 1.
- A swarm whose child fails at start-up prints that child's error and ends at once.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

from skyseg_edge import cli
from swarm_support import processes_mentioning, random_weights

#: A bad-value case must end this fast (seconds): no model load, no process started. Generous,
#: for a loaded machine; loading the models and starting nodes takes far longer.
FAST_S = 20

BAD_VALUES = [
    (["swarm", "--frames", "0"], "--frames", "positive integer"),
    (["swarm", "--frames", "-3"], "--frames", "positive integer"),
    (["leader", "--followers", "-1"], "--followers", "integer >= 0"),
    (["swarm", "--deadline-ms", "nan"], "--deadline-ms", "finite number > 0"),
    (["follower", "--id", "1", "--peer-wait-ms", "inf"], "--peer-wait-ms", "finite number > 0"),
    (["leader", "--wait-s", "-5"], "--wait-s", "finite number > 0"),
    (["swarm", "--cores", "99"], "--cores", "no core 99 here"),
    (["swarm", "--bn-topology", "star", "--bn-aggregation", "median"], "--bn-topology", "needs every peer's"),
    (["follower", "--id", "0"], "--id", "positive integer"),
    (["swarm", "--swarm", "a/b"], "--swarm", "must not contain ['/']"),
    (["leader", "--swarm", "sky*"], "--swarm", "must not contain ['*']"),
    (["follower", "--id", "1", "--swarm", "a$b"], "--swarm", "must not contain ['$']"),
    (["swarm", "--out", "{file}/out"], "--out", "is not a folder"),
    (["leader", "--out", "{file}"], "--out", "is not a folder"),
    (["follower", "--id", "1", "--zenoh-config", "{given}/missing.json5"], "--zenoh-config", "no file"),
    (["leader", "--zenoh-config", "{given}"], "--zenoh-config", "it is a folder"),
    (["swarm", "--dataset", "bogus"], "--dataset", "expected synthetic[:SEED[:N]], districts[:SEED[:N]], sdd:PATH or floodnet:PATH"),
    (["leader", "--dataset", "sdd:{given}/missing"], "--dataset", "not a Semantic Drone Dataset folder"),
    (["follower", "--id", "1", "--dataset", "synthetic:x"], "--dataset", "non-negative integers"),
    (["swarm", "--dataset", "synthetic:0:2", "--frames", "3"], "--frames", "has 2 scenes"),
    (["swarm", "--leader-weights", "{given}/missing.pt"], "--leader-weights", "no file"),
    (["leader", "--leader-weights", "{given}/missing.pt"], "--leader-weights", "no file"),
    (["swarm", "--follower-weights", "{given}/missing.pt"], "--follower-weights", "no file"),
    (["follower", "--id", "1", "--follower-weights", "{given}/missing.pt"], "--follower-weights", "no file"),
]


@pytest.fixture
def given(tmp_path):
    """A folder with what the cases name: a plain file and a corrupt checkpoint."""
    folder = tmp_path / "given"
    folder.mkdir()
    (folder / "file").write_text("a file, not a folder\n")
    (folder / "corrupt.pt").write_bytes(b"not a checkpoint\n")
    return folder


def skyseg_edge(*args, cwd, timeout=120):
    started = time.monotonic()
    completed = subprocess.run([sys.executable, "-m", "skyseg_edge", *args], cwd=cwd,
                               capture_output=True, text=True, timeout=timeout)
    return completed, time.monotonic() - started


def one_error_line(stderr: str) -> str:
    """stderr's only line, which must be an error line."""
    lines = stderr.splitlines()
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in stderr, stderr
    return lines[0]


@pytest.mark.parametrize(("argv", "option", "allowed"), BAD_VALUES, ids=[" ".join(v[0]) for v in BAD_VALUES])
def test_a_bad_value_is_one_clear_line_and_exit_code_2(argv, option, allowed, tmp_path, given):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    argv = [arg.format(file=given / "file", given=given) for arg in argv]
    corrupt = str(given / "corrupt.pt")
    weights = [] if any(arg.endswith("-weights") for arg in argv) else \
        ["--leader-weights", corrupt, "--follower-weights", corrupt]
    completed, elapsed_s = skyseg_edge(*argv, *weights, cwd=cwd)
    assert completed.returncode == 2, completed.stderr
    line = one_error_line(completed.stderr)
    assert f"argument {option}" in line and allowed in line, line
    assert elapsed_s < FAST_S
    assert list(cwd.iterdir()) == []  # nothing written: the checks stopped it
    assert sorted(p.name for p in given.iterdir()) == ["corrupt.pt", "file"]


def test_a_corrupt_checkpoint_is_one_line_and_exit_code_1_and_the_traceback_needs_v(tmp_path, given):
    argv = ["leader", "--followers", "0", "--frames", "1", "--out", str(tmp_path / "out"),
            "--leader-weights", str(given / "corrupt.pt")]
    completed, _ = skyseg_edge(*argv, cwd=tmp_path)
    assert completed.returncode == 1
    line = one_error_line(completed.stderr)
    assert line.startswith("error: cannot load the leader checkpoint: checkpoint ") and "corrupt.pt" in line
    verbose, _ = skyseg_edge("-v", *argv, cwd=tmp_path)
    assert verbose.returncode == 1 and "Traceback" in verbose.stderr


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return random_weights(tmp_path_factory.mktemp("weights"))


def test_a_port_in_use_is_one_line_and_exit_code_1(tmp_path, weights):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        completed, _ = skyseg_edge("leader", "--followers", "0", "--frames", "1", "--out", str(tmp_path / "out"),
                                   "--leader-weights", str(weights[0]), "--listen", f"tcp/127.0.0.1:{port}",
                                   cwd=tmp_path)
    assert completed.returncode == 1
    line = one_error_line(completed.stderr)
    assert line.startswith("error: cannot open a Zenoh session") and "Address already in use" in line
    assert ".rs:" not in line  # no Rust source locations


def test_a_zenoh_config_that_zenoh_refuses_is_one_line_and_exit_code_1(tmp_path, weights):
    config = tmp_path / "zenoh.json5"
    config.write_text("{ mode: 'peer', listen: \n")
    completed, _ = skyseg_edge("follower", "--id", "1", "--follower-weights", str(weights[1]),
                               "--zenoh-config", str(config), cwd=tmp_path)
    assert completed.returncode == 1
    line = one_error_line(completed.stderr)
    assert line.startswith(f"error: cannot read Zenoh config file {config}"), line


def test_an_unexpected_failure_is_one_line_with_its_type_and_v_gives_the_traceback(monkeypatch, capsys):
    from skyseg_edge.commands import router

    def fail(_args):
        raise RuntimeError("something broke\n  on a second line")

    monkeypatch.setattr(router, "run", fail)
    assert cli.main(["router"]) == 1
    assert capsys.readouterr().err == \
        "error: RuntimeError: something broke on a second line (run with -v for the traceback)\n"
    with pytest.raises(RuntimeError, match="something broke"):
        cli.main(["-v", "router"])


@pytest.mark.slow
@pytest.mark.parametrize("failing", ["follower", "leader"])
def test_a_swarm_child_that_fails_at_start_up_ends_the_swarm_with_its_error(failing, tmp_path, given, weights):
    leader, follower = (given / "corrupt.pt", weights[1]) if failing == "leader" else (weights[0], given / "corrupt.pt")
    out = tmp_path / "out"
    started = time.monotonic()
    completed = subprocess.run(
        [sys.executable, "-m", "skyseg_edge", "swarm", "--followers", "1", "--frames", "2", "--out", str(out),
         "--quiet", "--no-pictures", "--wait-s", "600", "--leader-weights", str(leader),
         "--follower-weights", str(follower)],
        capture_output=True, text=True, timeout=400)
    elapsed_s = time.monotonic() - started
    assert completed.returncode == 1, completed.stderr
    line = one_error_line(completed.stderr)
    name = "follower-1" if failing == "follower" else "the leader"
    assert line.startswith(f"error: {name} exited with code 1") and \
        f"cannot load the {failing} checkpoint: checkpoint {given / 'corrupt.pt'}" in line, line
    assert elapsed_s < 300  # the leader would have waited --wait-s 600 for the follower
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "failed" and f"cannot load the {failing} checkpoint" in status["reason"]
    assert not processes_mentioning(str(out))
