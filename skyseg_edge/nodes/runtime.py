"""What every node process sets up before its loop: CPU share, world, models, clocks, radio.

The leader and follower commands call these and then hand everything to their node class, so
the two agree on what a mission option means.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from pathlib import Path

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


def configure_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")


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


def weights_path(explicit: str, role: str) -> Path:
    """The checkpoint a role loads: the explicit one, else the shipped default."""
    from skyseg_edge.models import DEFAULT_WEIGHTS

    path = Path(explicit) if explicit else DEFAULT_WEIGHTS[role]
    if not path.exists():
        raise SystemExit(f"error: no checkpoint at {path}; train one with `skyseg-edge train {role}` "
                         f"or pass --{role.split('-')[0]}-weights")
    return path
