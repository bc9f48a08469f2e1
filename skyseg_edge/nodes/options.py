"""Command-line options of the node processes: the groups every node takes, the frame loop's
timing (how long the leader and the followers wait), and the checks of their values that
argparse cannot make alone (`check_node_arguments`)."""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
from pathlib import Path

from skyseg_edge.arguments import UsageError, positive_float, torch_device_name
from skyseg_edge.config import add_mission_arguments, mission_config_from_args
from skyseg_edge.data.datasets import DatasetError, open_dataset
from skyseg_edge.emulation import add_emulation_arguments
from skyseg_edge.presets import add_preset_argument
from skyseg_edge.transport.keys import validate_swarm
from skyseg_edge.transport.options import add_zenoh_arguments

log = logging.getLogger(__name__)

DEFAULT_DEADLINE_MS = 20_000.0
DEFAULT_PEER_WAIT_MS = 5_000.0


def add_timing_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("timing")
    group.add_argument("--deadline-ms", type=positive_float, default=DEFAULT_DEADLINE_MS,
                       help="wall ms the leader waits for a frame's results before fusing what arrived "
                            "(default: %(default)s)")
    group.add_argument("--pipeline", action=argparse.BooleanOptionalAction, default=False,
                       help="the leader segments frame t+1 while it collects and fuses frame t "
                            "(docs/runtime.md; --preset fast turns it on, --no-pipeline off)")
    group.add_argument("--peer-wait-ms", type=positive_float, default=DEFAULT_PEER_WAIT_MS,
                       help="wall ms a follower waits for its peers' BN statistics of its previous frame "
                            "before it starts the next; in the star BN topology also how long the leader "
                            "gathers a frame's statistics before it aggregates them (default: %(default)s)")


def add_compute_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("compute")
    group.add_argument("--torch-device", type=torch_device_name, default="cpu", metavar="DEVICE",
                       help="where torch runs the node's model: cpu, cuda or cuda:N (default: %(default)s); "
                            "the device clock follows --board either way")


#: Options of one role only, by role: the other role's node accepts them (the launcher and a
#: mission file give every node the same options) but does not list them in its --help.
ROLE_OPTIONS = {
    "leader": ("--leader-weights", "--selector", "--token-score", "--stage-weights", "--fusion", "--deadline-ms",
               "--pipeline"),
    "follower": ("--follower-weights", "--bn-aggregation"),
}


def add_node_arguments(parser: argparse.ArgumentParser, *, zenoh: bool = True, role: str | None = None) -> None:
    """The option groups of a node process: the preset, mission, compute, emulation, Zenoh and timing. The
    swarm launcher takes them all but Zenoh (it chooses its children's endpoints) and passes
    them on. `--config FILE` gives any of them its value from a mission file (`mission_file`).
    A node of `role` leaves the other role's options (`ROLE_OPTIONS`) out of its --help."""
    parser.add_argument("--config", metavar="FILE",
                        help="a mission file (TOML) with option values; the command line wins (docs/runtime.md)")
    add_preset_argument(parser)
    add_mission_arguments(parser)
    add_compute_arguments(parser)
    add_emulation_arguments(parser)
    if zenoh:
        add_zenoh_arguments(parser)
    add_timing_arguments(parser)
    hidden = {option for other, options in ROLE_OPTIONS.items() if other != role and role is not None
              for option in options}
    for action in parser._actions:
        if hidden.intersection(action.option_strings):
            action.help = argparse.SUPPRESS


def add_record_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """`--record FILE.mcap`: record `what` as an MCAP file (docs/recording.md)."""
    parser.add_argument("--record", metavar="FILE.mcap",
                        help=f"record {what} as MCAP: every wire message as it travelled "
                             "(needs pip install 'skyseg-edge[record]'; docs/recording.md)")


def add_web_argument(parser: argparse.ArgumentParser) -> None:
    """`--web HOST:PORT`: the leader's live view (docs/recording.md)."""
    parser.add_argument("--web", metavar="HOST:PORT",
                        help="serve a read-only live view of the mission on HOST:PORT (PORT alone: 127.0.0.1); "
                             "beyond loopback only over TLS with --secure (needs pip install 'skyseg-edge[web]')")


def _check_web(address: str, secure_dir: str | None) -> None:
    from skyseg_edge.live.server import WebAddressError, check_web_address

    try:
        check_web_address(address, secure_dir)
    except WebAddressError as error:
        raise UsageError("--web", str(error)) from None
    try:
        import aiohttp  # noqa: F401  (only whether it is there)
    except ImportError:
        raise UsageError("--web", "the live view needs aiohttp: pip install 'skyseg-edge[web]'") from None


def _check_record(path: str) -> None:
    """`--record` names a .mcap file in a folder that can be written, and mcap is installed."""
    if Path(path).suffix != ".mcap" or Path(path).name == ".mcap":
        raise UsageError("--record", f"expected a file name ending in .mcap, got {path!r}")
    if Path(path).is_dir():
        raise UsageError("--record", f"{path} is a folder")
    check_writable_folder("--record", Path(path).parent)
    try:
        import mcap  # noqa: F401  (only whether it is there)
    except ImportError:
        raise UsageError("--record", "recording needs the mcap package: pip install 'skyseg-edge[record]'") from None


def check_writable_folder(option: str, path: str | os.PathLike) -> None:
    """UsageError unless `path` is a folder this process can write in, or one it can create
    (nothing is created: the nearest existing parent must be a writable folder)."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise UsageError(option, f"{path} is not a folder")
        try:
            with tempfile.TemporaryFile(dir=path):
                pass
        except OSError as error:
            raise UsageError(option, f"cannot write in {path}: {error.strerror}") from None
        return
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(option, f"cannot create {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(option, f"cannot create {path}: {parent} is not writable")


def _check_file(option: str, path: str) -> None:
    if not Path(path).is_file():
        raise UsageError(option, f"no file {path}" + (" (it is a folder)" if Path(path).is_dir() else ""))


def check_node_arguments(args: argparse.Namespace, command: str) -> None:
    """The values argparse cannot check alone, for `command` (`leader`, `follower` or `swarm`),
    before anything loads: the swarm name is one key chunk, the data set opens and holds the
    frames, the checkpoints and the Zenoh config file named exist, the output folders can be
    written, a follower's id is one of the swarm's, the BN topology fits the aggregation, this torch can use the --torch-device, and
    last, each checkpoint the command flies (named or shipped) segments as many classes as the
    data set has (`check_checkpoint_classes`). Raises UsageError naming the option."""
    if command == "follower" and not 1 <= args.id <= args.followers:
        raise UsageError("--id", f"{args.id} is not a follower of this swarm: ids are 1..{args.followers} (--followers)")
    try:
        mission_config_from_args(args)
    except ValueError as error:  # the mission's options that only make sense together
        raise UsageError("--bn-topology", str(error)) from None
    try:
        validate_swarm(args.swarm)
    except ValueError as error:
        raise UsageError("--swarm", f"{error} (one key chunk: no / * $ # ?)") from None
    try:
        dataset = open_dataset(args.dataset, args.split)
    except DatasetError as error:
        raise UsageError("--dataset", str(error)) from None
    if args.first_scene < 0:
        raise UsageError("--first-scene", f"expected an integer >= 0, got {args.first_scene}")
    frames = getattr(args, "frames", None)
    if frames is not None and args.first_scene + frames > len(dataset):
        raise UsageError("--frames", f"the {args.split} split of {args.dataset} has {len(dataset)} scenes; "
                                     f"frames {args.first_scene}..{args.first_scene + frames - 1} do not fit")
    roles = ("leader", "follower") if command == "swarm" else (command,)
    for role in roles:
        weights = getattr(args, f"{role}_weights")
        if weights:
            _check_file(f"--{role}-weights", weights)
    if getattr(args, "zenoh_config", None):
        _check_file("--zenoh-config", args.zenoh_config)
    if getattr(args, "out", None) is not None:
        check_writable_folder("--out", args.out)
    if getattr(args, "report", None):
        check_writable_folder("--report", Path(args.report).parent)
    if args.scene_cache:
        check_writable_folder("--scene-cache", args.scene_cache)
    if getattr(args, "record", None):
        _check_record(args.record)
    if getattr(args, "web", None):
        secure = "issued for the run" if command == "swarm" and not args.insecure else getattr(args, "secure", None)
        _check_web(args.web, secure)
    if args.torch_device != "cpu":
        from skyseg_edge.models import torch_device

        try:
            torch_device(args.torch_device)
        except ValueError as error:
            raise UsageError("--torch-device", str(error)) from None
    for role in roles:
        check_checkpoint_classes(f"--{role}-weights", getattr(args, f"{role}_weights"), role, dataset, args.dataset)


def check_checkpoint_classes(option: str, weights: str, role: str, dataset, spec: str) -> None:
    """UsageError unless the checkpoint a role flies (`weights`, else the shipped one) has as many
    classes as `dataset`; a warning when the counts agree and the names do not. The file's header
    only is read (`models.read_checkpoint_info`); a file that cannot be read is left to the
    node's model load, which says why (exit code 1)."""
    from skyseg_edge.models import read_checkpoint_info, shipped_weights

    path = Path(weights) if weights else shipped_weights(role, spec)
    try:
        info = read_checkpoint_info(path)
    except (OSError, ValueError):
        return
    names = tuple(dataset.class_names)
    which = f"{path}" if weights else f"the shipped {role} checkpoint {path}"
    if info.num_classes != len(names):
        raise UsageError(option, f"{which} segments {info.num_classes} classes but {spec} has {len(names)}; "
                                 f"pass a checkpoint made for it (skyseg-edge train {role} --dataset {spec} "
                                 f"--output FILE, or skyseg-edge models import)")
    if info.class_names != names:
        log.warning("%s names its %d classes %s; %s names them %s", which, len(names), ", ".join(info.class_names),
                    spec, ", ".join(names))
