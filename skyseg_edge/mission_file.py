"""Mission files: `--config mission.toml` gives the options of `swarm`, `leader` and `follower`
their values, so that every UAV of a swarm reads the same mission from one file.

    # mission.toml
    followers = 3
    corruption = "fog"
    grid = "2x2"
    board = "tx2-maxn"
    deadline-ms = 20000

    [leader]
    frames = 20

    [follower]
    peer-wait-ms = 5000

Keys are the commands' long option names without `--` (`deadline-ms` or `deadline_ms`); a
switch is a boolean (`adapt = false` is `--no-adapt`). A top-level key applies to each of the
three commands that takes the option; a table named after a command (`[swarm]`, `[leader]`,
`[follower]`) applies to that command alone, over the top level. The command line wins over the
file, the file over a preset (`--preset`, `presets.py`), the preset over the defaults. A key no command takes, a value its option refuses, a table
of another name: one error line naming the file and the key (exit code 2). Options a command
requires (`follower --id`) stay on its command line. `skyseg-edge config show` prints the
merged result.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from skyseg_edge.arguments import DeprecatedSpelling, UsageError
from skyseg_edge.presets import PAPER, preset_defaults

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: The commands a mission file configures.
FILE_COMMANDS = ("swarm", "leader", "follower")
#: Options a mission file cannot set: the file itself, and what says what to print.
_NOT_IN_FILES = frozenset({"config", "help", "version"})


def read_mission_file(path: str | Path) -> dict[str, Any]:
    """The tables of a mission file; UsageError (`--config`) if it cannot be read as TOML."""
    try:
        with open(path, "rb") as file:
            return tomllib.load(file)
    except OSError as error:
        raise UsageError("--config", f"cannot read {path}: {error.strerror}") from None
    except tomllib.TOMLDecodeError as error:
        raise UsageError("--config", f"{path} is not TOML: {error}") from None


def _long_options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """A command's actions by long option name without `--`."""
    return {option[2:]: action for action in parser._actions for option in action.option_strings
            if option.startswith("--") and option[2:] not in _NOT_IN_FILES}


def _text(value: Any) -> str:
    """A TOML scalar or array as the command line would spell it (arrays comma-joined)."""
    if isinstance(value, list):
        return ",".join(_text(item) for item in value)
    return str(value)


def _value(parser: argparse.ArgumentParser, action: argparse.Action, key: str, value: Any, path: Path) -> Any:
    """What `action` stores for the file's `value` of `key`, checked as the command line would."""
    where = f"{path}: {key}"
    if isinstance(action, DeprecatedSpelling):
        raise UsageError("--config", f"{where}: the option is now {action.replacement.lstrip('-')}")
    if isinstance(action.const, bool) and action.nargs == 0:  # a switch: --adapt / --no-adapt
        if not isinstance(value, bool):
            raise UsageError("--config", f"{where}: expected true or false, got {value!r}")
        return action.const if value else not action.const
    if action.nargs == 0:
        raise UsageError("--config", f"{where}: this option takes no value a file can give")
    try:
        return parser._get_values(action, [_text(value)])  # argparse's own type and choices checks
    except argparse.ArgumentError as error:
        raise UsageError("--config", f"{where}: {error.message}") from None


def file_defaults(parsers: dict[str, argparse.ArgumentParser], command: str, path: str | Path) -> dict[str, Any]:
    """The option values (by `dest`) the mission file at `path` gives `command`, whose parser is
    `parsers[command]`; `parsers` holds every command's, to tell an option of another command
    (ignored) from a key no command takes (UsageError)."""
    path = Path(path)
    tables = read_mission_file(path)
    options = {name: _long_options(parsers[name]) for name in FILE_COMMANDS if name in parsers}
    top = {key: value for key, value in tables.items() if not isinstance(value, dict)}
    for name, table in tables.items():
        if isinstance(table, dict) and name not in FILE_COMMANDS:
            raise UsageError("--config", f"{path}: [{name}] is not a command's table (tables: "
                                         f"{', '.join(FILE_COMMANDS)})")
    sections = {name: table for name, table in tables.items() if isinstance(table, dict)}
    for scope, table in [("", top)] + [(f"[{name}] ", table) for name, table in sections.items()]:
        for key in table:
            if not any(key.replace("_", "-") in known for known in options.values()):
                raise UsageError("--config", f"{path}: {scope}{key} is not an option of "
                                             f"{', '.join(FILE_COMMANDS)}")
    given = {**top, **sections.get(command, {})}
    own = options[command]
    defaults: dict[str, Any] = {}
    for key, value in given.items():
        action = own.get(key.replace("_", "-"))
        if action is None:
            if key in sections.get(command, {}):
                raise UsageError("--config", f"{path}: [{command}] {key} is not an option of {command}")
            continue  # another command's option
        defaults[action.dest] = _value(parsers[command], action, key, value, path)
    return defaults


def parse_with_mission_file(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """`parser.parse_args(argv)`; when the command is one of `FILE_COMMANDS` and has `--config
    FILE`, parsed again over that file's values (the command line wins); then, if the command
    takes `--preset` (`presets.py`) and it names another preset than the defaults', parsed again
    over the preset's values where neither the command line nor the file gave one. `parser` is
    the whole command line's, with its subcommands; a bad file is the command's usage error
    (exit 2)."""
    args = parser.parse_args(argv)
    if args.command not in FILE_COMMANDS:
        return args
    parsers = _subcommand_parsers(parser)
    given: dict[str, Any] = {}
    path = getattr(args, "config", None)
    if path is not None:
        try:
            given = file_defaults(parsers, args.command, path)
        except UsageError as error:
            parsers[args.command].error(" ".join(str(error).split()))
        parsers[args.command].set_defaults(**given)
        args = parser.parse_args(argv)
    if getattr(args, "preset", PAPER) != PAPER:
        own = {action.dest for action in parsers[args.command]._actions}
        parsers[args.command].set_defaults(**{dest: value for dest, value in preset_defaults(args.preset).items()
                                              if dest in own and dest not in given})
        args = parser.parse_args(argv)
    return args


def _subcommand_parsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise ValueError("a parser without subcommands")


def format_mission(parser: argparse.ArgumentParser, args: argparse.Namespace) -> str:
    """The option values of `args` (parsed by the command's `parser`) as a mission file: one
    `key = value` line per option that has a value, in the order `--help` lists them."""
    lines = []
    for key, action in _long_options(parser).items():
        if isinstance(action, DeprecatedSpelling) or action.nargs == 0 and action.const is not True:
            continue  # old spellings, --no-x (its --x says it), -v-like constants
        value = getattr(args, action.dest, None)
        if value is not None and value not in ("", (), []):  # unset: the option's own fallback
            lines.append(f"{key} = {_toml(action.dest, value)}")
    return "\n".join(lines) + "\n"


def _toml(dest: str, value: Any) -> str:
    """`value` of option `dest` in TOML, spelled so that the option reads it back."""
    import json

    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)) and not isinstance(value, str):
        return repr(value)
    if dest == "grid":
        return json.dumps(f"{value[0]}x{value[1]}")
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml(dest, item) for item in value) + "]"
    if not isinstance(value, str) and hasattr(value, "name"):  # a board or link profile
        return json.dumps(value.name)
    return json.dumps(str(value))
