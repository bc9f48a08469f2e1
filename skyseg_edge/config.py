"""Mission options shared by `leader`, `follower`, `swarm` and the evaluator.

Every process of a swarm must agree on who flies (the swarm's name and its followers' ids
1..`followers`), what it flies over and how it computes (data set, split, weather, seed,
selection grid, models, adaptation), so these options live in one dataclass with
one parser and one way back to command-line arguments (`to_args`), which the swarm launcher
uses to start its children with exactly its own options.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass

from skyseg_edge.arguments import DATASET_HELP, non_negative_int
from skyseg_edge.data import PAPER_CAMERAS, WEATHERS
from skyseg_edge.fusion import FUSION_METHODS
from skyseg_edge.protocol import PAPER_WIRE, WIRES
from skyseg_edge.selection import DEFAULT_TOKEN_SCORE, PAPER_STAGE_WEIGHTS, SELECTORS, TOKEN_SCORES

DEFAULT_SWARM = "skyseg"

#: How a follower combines its BN statistics with its peers' (`adapt.bn.aggregate_statistics`).
BN_AGGREGATIONS = ("mean", "median")
#: The paper's rule, the plain mean over the follower and its peers: the paper-reproduction tables.
PAPER_BN_AGGREGATION = "mean"
#: The missions' rule: the paper's. The median, which bounds what one faulty peer can do, is
#: opt-in: on honest validation data it cost more than 0.2 mIoU points (docs/algorithms.md).
DEFAULT_BN_AGGREGATION = PAPER_BN_AGGREGATION
#: How the leader reads the paper's LN adaptation (`adapt.ln`): per channel, or one of the two
#: literal scalar readings.
LN_FORMS = ("channel", "scalar", "scalar-norm")
#: The form a leader adapts with, chosen on the validation split (docs/algorithms.md).
DEFAULT_LN_FORM = "channel"

#: Where the followers' BN statistics go (`adapt.star`): `all-to-all`, the paper's (each follower
#: to every other participant), or `star` (each follower to the leader, which returns to each
#: participant the mean of the others': one payload out and one in per follower and frame).
ALL_TO_ALL = "all-to-all"
STAR = "star"
BN_TOPOLOGIES = (ALL_TO_ALL, STAR)
PAPER_BN_TOPOLOGY = ALL_TO_ALL


def check_bn_topology(topology: str) -> str:
    """`topology` if it is one of `BN_TOPOLOGIES`, else ValueError."""
    if topology not in BN_TOPOLOGIES:
        raise ValueError(f"unknown BN topology {topology!r}; choose one of {', '.join(BN_TOPOLOGIES)}")
    return topology


def parse_grid(text: str) -> tuple[int, int]:
    """'ROWSxCOLS' -> (rows, cols)."""
    try:
        rows, cols = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ROWSxCOLS such as 2x2, got {text!r}") from None
    if rows <= 0 or cols <= 0:
        raise argparse.ArgumentTypeError(f"grid sizes must be positive, got {text!r}")
    return rows, cols


def parse_weights(text: str) -> tuple[float, ...]:
    try:
        weights = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected four comma-separated stage weights, got {text!r}") from None
    if len(weights) != 4:
        raise argparse.ArgumentTypeError(f"expected four stage weights (one per SegFormer stage), got {len(weights)}")
    return weights


@dataclass(frozen=True)
class MissionConfig:
    """What the swarm flies over and how it computes. Field names are the CLI's option names."""

    dataset: str = "synthetic"
    split: str = "test"
    first_scene: int = 0
    corruption: str = "clean"
    severity: int = 5
    seed: int = 0
    grid: tuple[int, int] = (2, 2)
    camera: str = ""
    low_cost: bool = False
    selector: str = "attention"
    token_score: str = DEFAULT_TOKEN_SCORE
    stage_weights: tuple[float, ...] = PAPER_STAGE_WEIGHTS
    fusion: str = "probability"
    adapt: bool = True
    bn_aggregation: str = DEFAULT_BN_AGGREGATION
    bn_gate: bool = True
    bn_topology: str = PAPER_BN_TOPOLOGY
    wire: str = PAPER_WIRE
    leader_weights: str = ""
    follower_weights: str = ""
    swarm: str = DEFAULT_SWARM
    followers: int = 3
    scene_cache: str = ""

    def __post_init__(self) -> None:
        if check_bn_topology(self.bn_topology) == STAR and self.bn_aggregation != "mean":
            raise ValueError(f"--bn-topology star aggregates at the leader with the mean; the {self.bn_aggregation} "
                             "needs every peer's statistics at each follower (--bn-topology all-to-all)")

    @property
    def follower_ids(self) -> range:
        """The ids of the swarm's followers: 1..followers. No node accepts another."""
        return range(1, self.followers + 1)

    def to_args(self) -> list[str]:
        """Command-line arguments that parse back to this configuration."""
        args: list[str] = []
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            option = "--" + f.name.replace("_", "-")
            if f.name in ("adapt", "bn_gate"):
                args.append(option if value else f"--no-{option[2:]}")
            elif f.name == "low_cost":
                args += ["--low-cost"] if value else []
            elif f.name == "grid":
                args += [option, f"{value[0]}x{value[1]}"]
            elif f.name == "stage_weights":
                args += [option, ",".join(repr(w) for w in value)]
            elif value != "":
                args += [option, str(value)]
        return args


def add_mission_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every process of a swarm shares."""
    d = MissionConfig()
    group = parser.add_argument_group("mission (every UAV of a swarm must agree on these)")
    group.add_argument("--dataset", default=d.dataset,
                       help=f"{DATASET_HELP} (default: %(default)s)")
    group.add_argument("--split", default=d.split, choices=["train", "val", "test"], help="data split (default: %(default)s)")
    group.add_argument("--first-scene", type=int, default=d.first_scene, help="scene index of frame 0 (default: %(default)s)")
    group.add_argument("--corruption", default=d.corruption, choices=WEATHERS,
                       help="weather shift applied to every capture (default: %(default)s)")
    group.add_argument("--severity", type=int, default=d.severity, choices=range(1, 6), metavar="1-5",
                       help="corruption severity (default: %(default)s)")
    group.add_argument("--seed", type=int, default=d.seed, help="seed of captures and random selection (default: %(default)s)")
    group.add_argument("--grid", type=parse_grid, default=d.grid, help="selection grid ROWSxCOLS (default: 2x2)")
    group.add_argument("--camera", default=d.camera, choices=tuple(PAPER_CAMERAS),
                       help="capture sizes: sdd (600x400, fused 1200x800) or floodnet (400x300, fused 800x600) "
                            "(default: the data set's own)")
    group.add_argument("--low-cost", action="store_true", default=d.low_cost,
                       help="low-cost sensors: blur and noise on every capture")
    group.add_argument("--selector", default=d.selector, choices=[s for s in SELECTORS if s != "oracle"],
                       help="how the leader picks cells (default: %(default)s)")
    group.add_argument("--token-score", default=d.token_score, choices=TOKEN_SCORES,
                       help="per-token attention score (default: %(default)s)")
    group.add_argument("--stage-weights", type=parse_weights, default=d.stage_weights,
                       help="w1,w2,w3,w4 of the stage weighted sum (default: 0.1,0.2,0.3,0.4)")
    group.add_argument("--fusion", default=d.fusion, choices=FUSION_METHODS, help="fusion method (default: %(default)s)")
    group.add_argument("--adapt", dest="adapt", action="store_true", default=d.adapt,
                       help="LN adaptation on the leader, cross-device BN adaptation on followers (default)")
    group.add_argument("--no-adapt", dest="adapt", action="store_false", help="no test-time adaptation")
    group.add_argument("--bn-aggregation", default=d.bn_aggregation, choices=BN_AGGREGATIONS,
                       help="how a follower combines its BN statistics with its peers': mean (the paper's) or "
                            "the coordinate-wise median, robust to one faulty peer of three or more "
                            "(default: %(default)s)")
    group.add_argument("--bn-gate", dest="bn_gate", action="store_true", default=d.bn_gate,
                       help="refuse peers' BN statistics that replay earlier ones or lie beyond what any "
                            "honest capture shows (default; adapt/gate.py)")
    group.add_argument("--no-bn-gate", dest="bn_gate", action="store_false",
                       help="let every well-formed member's BN statistics into the adaptation")
    group.add_argument("--bn-topology", default=d.bn_topology, choices=BN_TOPOLOGIES,
                       help="where followers send their BN statistics: all-to-all (to every other participant, "
                            "the paper's) or star (to the leader, which gates them and returns to each "
                            "participant the mean of the others'; needs --bn-aggregation mean) "
                            "(default: %(default)s)")
    group.add_argument("--wire", default=d.wire, choices=WIRES,
                       help="how followers encode their results: paper (int16 labels + float32 probabilities, "
                            "H*W*6 bytes) or compact (uint8 labels + 4-bit confidence, zstd; the leader fuses "
                            "the bins' midpoints); the leader refuses a result in the other (default: %(default)s)")
    group.add_argument("--leader-weights", default=d.leader_weights, help="leader checkpoint (default: the shipped one)")
    group.add_argument("--follower-weights", default=d.follower_weights, help="follower checkpoint (default: the shipped one)")
    group.add_argument("--swarm", default=d.swarm, help="swarm name, the root of every key (default: %(default)s)")
    group.add_argument("--followers", type=non_negative_int, default=d.followers,
                       help="the swarm's followers, ids 1..N: the leader waits for them, and no node accepts "
                            "another id (default: %(default)s)")
    group.add_argument("--scene-cache", default=d.scene_cache,
                       help="folder where generated scenes are cached for all processes (default: none)")


def mission_config_from_args(args: argparse.Namespace) -> MissionConfig:
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(MissionConfig)}
    return MissionConfig(**values)
