"""What every node process sets up before its loop: CPU share, world, models, clocks, radio,
its Zenoh transport.

The leader and follower commands call these and then hand everything to their node class, so
the two agree on what a mission option means. What can fail here for reasons outside the
program (a checkpoint that cannot be read, a port in use, a configuration Zenoh refuses) fails
as a `CommandError`: one line, exit code 1.
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass
from pathlib import Path

from skyseg_edge.arguments import CommandError
from skyseg_edge.config import MissionConfig, mission_config_from_args
from skyseg_edge.emulation import CpuShare, DeviceClock, EmulationSettings, apply_cpu_share, pin_to_cores
from skyseg_edge.emulation.radio import Radio
from skyseg_edge.world import World, mission_world

#: Compute threads of a node process unless --threads says otherwise.
DEFAULT_NODE_THREADS = 1
#: How long a starting node looks for another live process holding its role and id
#: (`Transport.claim`) before it loads its models.
CLAIM_WAIT_S = 0.75


@dataclass
class NodeContext:
    config: MissionConfig
    emulation: EmulationSettings
    world: World
    clock: DeviceClock
    radio: Radio


def node_radio(args: argparse.Namespace, node: str) -> Radio:
    """Pin the process to its cores and build its radio: what the node's Transport needs, so it
    can open and claim its id before the world and the models load."""
    emulation = EmulationSettings.from_args(args)
    pin_to_cores(emulation.cores)
    return Radio(node, emulation.link, emulation.link_seed)


def node_context(args: argparse.Namespace, radio: Radio) -> NodeContext:
    """Apply the CPU share and build the node's world and device clock; `radio` is the one
    `node_radio` gave the node's Transport."""
    emulation = EmulationSettings.from_args(args)
    apply_cpu_share(CpuShare(threads=emulation.threads or DEFAULT_NODE_THREADS, cores=emulation.cores))
    config = mission_config_from_args(args)
    return NodeContext(
        config=config,
        emulation=emulation,
        world=mission_world(config),
        clock=DeviceClock(emulation.device, emulation.pace),
        radio=radio,
    )


def weights_path(explicit: str, role: str, dataset: str) -> Path:
    """The checkpoint a role loads: the explicit one, else the one shipped for `dataset` (a spec)."""
    from skyseg_edge.models import shipped_weights

    path = Path(explicit) if explicit else shipped_weights(role, dataset)
    if not path.exists():
        raise CommandError(f"no checkpoint at {path}; train one with `skyseg-edge train {role}` "
                           f"or pass --{role.split('-')[0]}-weights")
    return path


def load_weights(explicit: str, role: str, dataset: str):
    """The role's checkpoint (`weights_path`), loaded; CommandError if it cannot be."""
    from skyseg_edge.models import load_checkpoint

    path = weights_path(explicit, role, dataset)
    try:
        return load_checkpoint(path)
    except (OSError, ValueError) as error:
        raise CommandError(f"cannot load the {role} checkpoint: {error}") from error


#: Where in Zenoh's Rust sources an error was raised (" at /root/.cargo/.../tcp.rs:61."): noise
#: in a message for the person who runs the command.
_RUST_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")


def open_recorder(args: argparse.Namespace, node: str):
    """The node's `MissionRecorder` for `--record FILE.mcap` (a context manager), or a
    `nullcontext` of None without it; CommandError if the file cannot be written."""
    import contextlib

    if not getattr(args, "record", None):
        return contextlib.nullcontext()
    from skyseg_edge.recording.recorder import MissionRecorder, RecordingUnavailable

    mission = {name: value for name, value in vars(args).items() if not name.startswith("_")}
    try:
        return MissionRecorder(args.record, node=node, swarm=args.swarm, mission=mission)
    except (OSError, RecordingUnavailable) as error:
        raise CommandError(f"cannot record to {args.record}: {error}") from error


def open_live_view(args: argparse.Namespace):
    """The leader's started `LiveView` for `--web HOST:PORT` (a context manager that stops it),
    over TLS with the leader's identity under `--secure DIR`; a `nullcontext` of None without
    `--web`; CommandError if the address cannot be bound."""
    import contextlib

    if not getattr(args, "web", None):
        return contextlib.nullcontext()
    from skyseg_edge.certs import identity_files
    from skyseg_edge.live.server import LiveView, check_web_address, tls_context

    host, port, tls = check_web_address(args.web, args.secure)
    context = None
    if tls:
        identity = identity_files(args.secure, "leader")
        try:
            context = tls_context(identity.certificate, identity.private_key)
        except (OSError, ValueError) as error:
            raise CommandError(f"cannot serve the live view over TLS with {identity.certificate}: {error}") from error
    live = LiveView(host, port, swarm=args.swarm, frames=args.frames, followers=args.followers,
                    ssl_context=context)
    try:
        live.start()
    except OSError as error:
        raise CommandError(f"cannot serve the live view on {host}:{port}: {error.strerror or error}") from error
    return contextlib.closing(live)


def open_transport(args: argparse.Namespace, role: str, node_id: int, radio: Radio, recorder=None):
    """The node's Transport (a context manager) with its Zenoh settings from `args`, for the
    swarm's followers 1..`--followers`, in real time under `--pace realtime`, with its role and
    id claimed (`Transport.claim`), results sent and accepted in the mission's `--wire` only,
    every payload it puts or takes handed to `recorder` (a `MissionRecorder`, or None); CommandError if Zenoh refuses the settings (a port in use, a
    configuration file it rejects) or another live process holds the id."""
    from skyseg_edge.emulation import Pace
    from skyseg_edge.transport import NodeIdTaken, Transport
    from skyseg_edge.transport.options import zenoh_settings

    try:
        transport = Transport(zenoh_settings(args, role), swarm=args.swarm, role=role, node_id=node_id, radio=radio,
                              followers=args.followers, realtime=args.pace is Pace.REALTIME,
                              tap=recorder.wire if recorder is not None else None, result_wire=args.wire)
    except (ConnectionError, ValueError) as error:
        raise CommandError(_RUST_LOCATION.sub("", str(error))) from error
    try:
        transport.claim(CLAIM_WAIT_S)
    except NodeIdTaken as error:
        transport.close()
        raise CommandError(str(error)) from error
    return transport
