"""Bad option values end the command before anything loads: one error line naming the option, exit 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

BAD_VALUES = [
    (["swarm", "--frames", "0"], "--frames", "positive integer"),
    (["swarm", "--frames", "-3"], "--frames", "positive integer"),
    (["leader", "--followers", "-1"], "--followers", "integer >= 0"),
    (["swarm", "--deadline-ms", "nan"], "--deadline-ms", "finite number > 0"),
    (["follower", "--id", "1", "--peer-wait-ms", "inf"], "--peer-wait-ms", "finite number > 0"),
    (["leader", "--wait-s", "-5"], "--wait-s", "finite number > 0"),
    (["swarm", "--cores", "99"], "--cores", "no core 99 here"),
]


@pytest.mark.parametrize(("argv", "option", "allowed"), BAD_VALUES, ids=[" ".join(v[0]) for v in BAD_VALUES])
def test_a_bad_value_is_one_clear_line_and_exit_code_2(argv, option, allowed, tmp_path):
    completed = subprocess.run([sys.executable, "-m", "skyseg_edge", *argv], cwd=tmp_path,
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2
    errors = [line for line in completed.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and option in errors[0] and allowed in errors[0], completed.stderr
    assert "Traceback" not in completed.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written: the parser stopped it
