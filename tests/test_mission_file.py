"""Mission files (`--config mission.toml`, skyseg_edge.mission_file) and `skyseg-edge config show`."""

from __future__ import annotations

import subprocess
import sys

import pytest

from skyseg_edge.cli import build_parser
from skyseg_edge.mission_file import format_mission, parse_with_mission_file

MISSION = """\
followers = 2
corruption = "fog"
grid = "3x2"
adapt = false
stage-weights = [0.25, 0.25, 0.25, 0.25]
deadline_ms = 900
board = "tx2-maxq"
frames = 7

[leader]
frames = 5

[follower]
peer-wait-ms = 1234
"""


def parse(*argv: str):
    return parse_with_mission_file(build_parser(), list(argv))


@pytest.fixture
def mission(tmp_path):
    path = tmp_path / "mission.toml"
    path.write_text(MISSION)
    return str(path)


def test_file_values_replace_the_defaults(mission):
    args = parse("swarm", "--config", mission)
    assert (args.followers, args.corruption, args.grid, args.adapt) == (2, "fog", (3, 2), False)
    assert args.stage_weights == (0.25, 0.25, 0.25, 0.25)
    assert args.deadline_ms == 900.0 and args.board.name == "tx2-maxq" and args.frames == 7
    assert parse("swarm").frames != 7, "without the file, the default"


def test_a_commands_table_wins_over_the_top_level_and_applies_to_it_alone(mission):
    assert parse("leader", "--config", mission).frames == 5
    follower = parse("follower", "--id", "2", "--config", mission)
    assert follower.peer_wait_ms == 1234.0 and follower.corruption == "fog"
    assert parse("swarm", "--config", mission).peer_wait_ms != 1234.0


@pytest.mark.parametrize("command", [["swarm"], ["leader"], ["follower", "--id", "1"]])
def test_a_preset_sets_the_wire_the_bn_topology_and_the_pipeline_together(command):
    paper, fast = parse(*command), parse(*command, "--preset", "fast")
    assert (paper.wire, paper.bn_topology, paper.pipeline) == ("paper", "all-to-all", False)
    assert (fast.wire, fast.bn_topology, fast.pipeline) == ("compact", "star", True)


def test_the_command_line_and_the_file_win_over_the_preset(tmp_path):
    path = tmp_path / "mission.toml"
    path.write_text('preset = "fast"\nwire = "paper"\n')
    args = parse("swarm", "--config", str(path))
    assert (args.preset, args.wire, args.bn_topology, args.pipeline) == ("fast", "paper", "star", True)
    args = parse("swarm", "--config", str(path), "--bn-topology", "all-to-all", "--wire", "compact")
    assert (args.wire, args.bn_topology, args.pipeline) == ("compact", "all-to-all", True)
    assert parse("swarm", "--preset", "fast", "--wire", "paper").wire == "paper"


def test_the_command_line_wins_over_the_file(mission):
    args = parse("swarm", "--config", mission, "--corruption", "snow", "--adapt", "--grid", "2x2")
    assert (args.corruption, args.adapt, args.grid) == ("snow", True, (2, 2))
    assert parse("swarm", "--corruption", "snow", "--config", mission).corruption == "snow", "wherever --config is"


@pytest.mark.parametrize("text, says", [
    ('gird = "2x2"\n', "gird is not an option of swarm, leader, follower"),
    ('grid = "3"\n', "grid: expected ROWSxCOLS"),
    ('corruption = "hail"\n', "corruption: invalid choice: 'hail'"),
    ("adapt = 1\n", "adapt: expected true or false"),
    ("followers = -1\n", "followers:"),
    ('device = "tx2-maxn"\n', "device: the option is now board"),
    ("[flyer]\nframes = 2\n", "[flyer] is not a command's table"),
    ("[swarm]\nid = 2\n", "[swarm] id is not an option of swarm"),
    ("frames = \n", "is not TOML"),
])
def test_a_bad_file_is_one_usage_error_naming_the_file_and_key(tmp_path, capsys, text, says):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SystemExit) as stopped:
        parse("swarm", "--config", str(path))
    assert stopped.value.code == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and says in error and str(path) in error, error


def test_another_commands_option_at_the_top_level_is_left_to_it(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text("bn-max-age = 3\nwait-s = 9\n")  # a follower's option and a leader's
    assert parse("follower", "--id", "1", "--config", str(path)).bn_max_age == 3
    assert parse("leader", "--config", str(path)).wait_s == 9.0


def test_config_show_prints_a_mission_file_that_reads_back_the_same(tmp_path, mission):
    shown = format_mission(*_command(parse("swarm", "--config", mission, "--seed", "4")))
    assert 'corruption = "fog"' in shown and "seed = 4" in shown and 'grid = "3x2"' in shown
    again = tmp_path / "again.toml"
    again.write_text(shown)
    assert format_mission(*_command(parse("swarm", "--config", str(again)))) == shown


def _command(args):
    return args._command_parser, args


def test_config_show_command(mission):
    done = subprocess.run([sys.executable, "-m", "skyseg_edge", "config", "show", "leader", "--config", mission],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "frames = 5\n" in done.stdout and "bn-max-age" not in done.stdout
