"""Options that mean the same in every command: `--log-level` / `-v`, `--json PATH|-`, `--threads`,
`--torch-device`, `--board`, and the old spellings that still work with a deprecation note."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from skyseg_edge.arguments import DEFAULT_LOG_LEVEL, log_level, write_json_output
from skyseg_edge.cli import build_parser

# -- --log-level -----------------------------------------------------------------------------


@pytest.mark.parametrize(("argv", "level"), [
    (["router"], DEFAULT_LOG_LEVEL),
    (["-v", "router"], "debug"),
    (["router", "-v"], "debug"),
    (["router", "--verbose"], "debug"),
    (["--log-level", "INFO", "models"], "info"),
    (["models", "--log-level", "error"], "error"),
    (["--log-level", "error", "leader", "-v"], "debug"),  # after the command, it wins
    (["-v", "train", "leader", "--log-level", "warning"], "warning"),
    (["deploy", "--log-level", "info", "health"], "info"),
    (["deploy", "netns", "down", "-v"], "debug"),
    (["deploy", "-v", "health", "--log-level", "error"], "error"),
    (["scenes", "--out", "x", "--log-level", "debug"], "debug"),
])
def test_every_command_takes_the_log_level_and_v_is_debug(argv, level):
    assert log_level(build_parser().parse_args(argv)) == level


def test_an_unknown_log_level_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as stopped:
        build_parser().parse_args(["eval", "--log-level", "chatty"])
    assert stopped.value.code == 2
    assert "argument --log-level: invalid choice: 'chatty'" in capsys.readouterr().err


def test_a_command_logs_at_its_log_level(tmp_path):
    """`cli.main` sets up the log: a node's INFO line shows at `--log-level info`, not by default."""
    script = ("import logging, sys\n"
              "from skyseg_edge import cli\n"
              "from skyseg_edge.commands import router\n"
              "router.run = lambda args: logging.getLogger('skyseg_edge.x').info('hello from a node') or 0\n"
              "sys.exit(cli.main(sys.argv[1:]))\n")
    quiet = subprocess.run([sys.executable, "-c", script, "router"], capture_output=True, text=True, timeout=60)
    chatty = subprocess.run([sys.executable, "-c", script, "router", "--log-level", "info"],
                            capture_output=True, text=True, timeout=60)
    assert quiet.returncode == chatty.returncode == 0
    assert "hello from a node" not in quiet.stderr
    assert "skyseg_edge.x INFO: hello from a node" in chatty.stderr


# -- old spellings ---------------------------------------------------------------------------


def test_board_is_the_emulated_board_and_device_still_works_with_a_note(capsys):
    parser = build_parser()
    assert parser.parse_args(["swarm", "--board", "tx2-maxq"]).board.name == "tx2-maxq"
    assert capsys.readouterr().err == ""
    assert parser.parse_args(["leader", "--device", "host"]).board.name == "host"
    assert "warning: --device is deprecated; write --board" in capsys.readouterr().err
    assert parser.parse_args(["follower", "--id", "1"]).board.name == "tx2-maxn"  # the default stays


def test_the_old_spellings_are_not_in_the_help(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["swarm", "--help"])
    out = capsys.readouterr().out
    assert "--board" in out and "--torch-device" in out and "--device " not in out


def test_train_writes_one_file_with_output_and_out_still_works_with_a_note(capsys):
    parser = build_parser()
    assert parser.parse_args(["train", "leader", "--output", "a.pt"]).output == "a.pt"
    assert capsys.readouterr().err == ""
    assert parser.parse_args(["train", "leader", "--out", "b.pt"]).output == "b.pt"
    assert "warning: --out is deprecated; write --output" in capsys.readouterr().err
    assert parser.parse_args(["train", "leader"]).output is None


def test_json_takes_a_path_and_a_bare_models_json_still_means_standard_output(capsys):
    parser = build_parser()
    assert parser.parse_args(["models", "--json", "rows.json"]).json == "rows.json"
    assert parser.parse_args(["models", "--json", "-"]).json == "-"
    assert parser.parse_args(["eval", "--json", "-"]).json == "-"
    assert parser.parse_args(["models"]).json is None
    assert capsys.readouterr().err == ""
    assert parser.parse_args(["models", "--json", "--runs", "1"]).json == "-"
    assert "--json without a path is deprecated; write --json -" in capsys.readouterr().err


def test_json_output_goes_to_the_file_or_to_standard_output(tmp_path, capsys):
    document = {"rows": [1, 2.5], "name": "x"}
    write_json_output(str(tmp_path / "new" / "doc.json"), document)
    assert json.loads((tmp_path / "new" / "doc.json").read_text()) == document
    assert capsys.readouterr().out == ""
    write_json_output("-", document)
    assert json.loads(capsys.readouterr().out) == document
    assert not (tmp_path / "-").exists()
    with pytest.raises(ValueError):
        write_json_output("-", {"x": float("nan")}, allow_nan=False)


# -- --threads -------------------------------------------------------------------------------


def test_threads_sets_torch_and_opencv_threads():
    import cv2
    import torch

    from skyseg_edge.emulation import set_compute_threads

    before = torch.get_num_threads(), cv2.getNumThreads()
    try:
        set_compute_threads(3)
        assert (torch.get_num_threads(), cv2.getNumThreads()) == (3, 3)
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])


@pytest.mark.parametrize("argv", [["scenes", "--out", "x", "--threads", "0"], ["train", "leader", "--threads", "0"],
                                  ["models", "--threads", "0"], ["swarm", "--threads", "0"]])
def test_threads_is_a_positive_integer_everywhere(argv, capsys):
    with pytest.raises(SystemExit) as stopped:
        build_parser().parse_args(argv)
    assert stopped.value.code == 2 and "argument --threads" in capsys.readouterr().err


# -- --torch-device --------------------------------------------------------------------------


@pytest.mark.parametrize(("text", "name"), [("cpu", "cpu"), ("CUDA", "cuda"), ("cuda:1", "cuda:1")])
def test_torch_device_names(text, name):
    assert build_parser().parse_args(["leader", "--torch-device", text]).torch_device == name


@pytest.mark.parametrize("text", ["gpu", "cpu:0", "cuda:", "cuda:x", "tx2-maxn"])
def test_a_torch_device_that_is_none_is_a_usage_error(text, capsys):
    with pytest.raises(SystemExit) as stopped:
        build_parser().parse_args(["follower", "--id", "1", "--torch-device", text])
    assert stopped.value.code == 2 and "argument --torch-device: expected cpu, cuda or cuda:N" in capsys.readouterr().err


def test_cuda_where_torch_has_none_is_one_line_and_exit_code_2_before_anything_loads(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this torch has CUDA")
    completed = subprocess.run([sys.executable, "-m", "skyseg_edge", "swarm", "--frames", "1", "--out",
                                str(tmp_path / "out"), "--torch-device", "cuda"],
                               capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert completed.returncode == 2
    lines = completed.stderr.strip().splitlines()
    assert len(lines) == 1 and "argument --torch-device: cuda: this torch" in lines[0] and "use cpu" in lines[0]
    assert not (tmp_path / "out").exists()


def test_the_models_run_and_adapt_on_the_named_torch_device(tmp_path):
    """`device="cpu"` puts the models, their adaptive layers and the peers' statistics on the
    CPU, and the step gives what the default gives."""
    import numpy as np
    import torch

    from skyseg_edge.adapt import record_bn_statistics, record_ln_statistics
    from skyseg_edge.models import create, load_checkpoint, save_checkpoint
    from skyseg_edge.pipeline import FollowerModel, LeaderModel, follower_step, leader_step

    torch.manual_seed(0)
    images = [torch.randn(1, 3, 64, 96) for _ in range(2)]
    model = create("segformer-b0", 4)
    save_checkpoint(tmp_path / "leader.pt", model, class_names=list("abcd"),
                    norm_stats=record_ln_statistics(model, images))
    model = create("deeplabv3plus-mobilenetv2", 4)
    save_checkpoint(tmp_path / "follower.pt", model, class_names=list("abcd"),
                    norm_stats=record_bn_statistics(model, images))
    image = np.random.default_rng(0).integers(0, 256, (64, 96, 3), dtype=np.uint8)

    leaders = [LeaderModel(load_checkpoint(tmp_path / "leader.pt"), **kwargs) for kwargs in ({}, {"device": "cpu"})]
    assert leaders[1].device == torch.device("cpu")
    assert {p.device.type for p in leaders[1].model.parameters()} == {"cpu"}
    outputs = [leader_step(leader, image, fused_hw=(64, 96), grid=(2, 2), k=2) for leader in leaders]
    assert np.array_equal(outputs[0].coarse_labels, outputs[1].coarse_labels)
    assert outputs[0].cells == outputs[1].cells

    followers = [FollowerModel(load_checkpoint(tmp_path / "follower.pt"), **kwargs)
                 for kwargs in ({}, {"device": "cpu"})]
    first = [follower_step(follower, image) for follower in followers]
    second = [follower_step(follower, image, peers=[out.statistics]) for follower, out in zip(followers, first)]
    assert np.array_equal(second[0].labels, second[1].labels)
    assert np.array_equal(second[0].statistics.means, second[1].statistics.means)


@pytest.mark.parametrize("role, other", [("leader", "follower"), ("follower", "leader")])
def test_a_node_lists_the_mission_and_its_own_options_not_the_other_roles_yet_accepts_them(role, other):
    from skyseg_edge.cli import build_parser
    from skyseg_edge.nodes.options import ROLE_OPTIONS

    parser = build_parser()
    node = {"leader": ["leader"], "follower": ["follower", "--id", "1"]}[role]
    sub = parser.parse_args(node)._command_parser
    # The options --help lists, each on a line of its own (another option's help may name one:
    # --preset's names what it sets).
    shown = {line.split()[0].rstrip(",") for line in sub.format_help().splitlines() if line.startswith("  --")}
    assert {"--corruption", "--followers"} <= shown, "the mission options"
    assert all(option in shown for option in ROLE_OPTIONS[role]), "its own"
    assert not any(option in shown for option in ROLE_OPTIONS[other]), "not the other role's"
    given = {"--leader-weights": "x.pt", "--follower-weights": "x.pt", "--selector": "random", "--token-score": "peak",
             "--stage-weights": "0.25,0.25,0.25,0.25", "--fusion": "replacement", "--deadline-ms": "5",
             "--pipeline": None, "--bn-aggregation": "median", "--bn-gate": None, "--no-bn-gate": None,
             "--peer-wait-ms": "5"}
    parser.parse_args(node + [word for option in ROLE_OPTIONS[other]
                              for word in (option, given[option]) if word is not None])
