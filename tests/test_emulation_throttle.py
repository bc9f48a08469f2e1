"""CPU throttling: spreading processes over cores, core lists, applying a share in a child."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from skyseg_edge.emulation.throttle import CpuShare, parse_cores, spread_processes, thread_environment


def test_processes_get_disjoint_blocks_when_cores_suffice():
    shares = spread_processes(3, cores=range(16))
    assert [s.cores for s in shares] == [tuple(range(0, 6)), tuple(range(6, 11)), tuple(range(11, 16))]
    assert [s.threads for s in shares] == [6, 5, 5]


def test_more_processes_than_cores_share_cores_round_robin():
    shares = spread_processes(4, cores=[0, 1])
    assert [s.cores for s in shares] == [(0,), (1,), (0,), (1,)]
    assert all(s.threads == 1 for s in shares)


def test_spreading_uses_the_available_cores_by_default():
    shares = spread_processes(1)
    assert sorted(shares[0].cores) == sorted(os.sched_getaffinity(0))


def test_spreading_needs_processes_and_cores():
    with pytest.raises(ValueError, match="at least 1 process"):
        spread_processes(0)
    with pytest.raises(ValueError, match="no cores"):
        spread_processes(2, cores=[])


def test_core_lists():
    assert parse_cores("0,1,4-6") == (0, 1, 4, 5, 6)
    assert parse_cores("") == ()
    assert CpuShare(threads=2, cores=(2, 3)).to_argument() == "2,3"
    with pytest.raises(ValueError, match="bad core list"):
        parse_cores("0,x")
    with pytest.raises(ValueError, match="twice"):
        parse_cores("0,0-1")


def test_thread_environment_caps_every_runtime():
    assert thread_environment(2) == {"OMP_NUM_THREADS": "2", "MKL_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "2"}


def test_a_child_applies_its_share():
    core = min(os.sched_getaffinity(0))
    code = (
        "import json, os, torch;"
        "from skyseg_edge.emulation.throttle import CpuShare, apply_cpu_share;"
        f"apply_cpu_share(CpuShare(threads=1, cores=({core},)));"
        "print(json.dumps([sorted(os.sched_getaffinity(0)), torch.get_num_threads()]))"
    )
    output = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert json.loads(output.stdout) == [[core], 1]
