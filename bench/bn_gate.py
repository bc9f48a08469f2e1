"""How far honest BN statistics lie from the source statistics: the BN gate's bound.

    python -m bench bn_gate [--quick] [--follower-weights PATH] [--threads 2]

The shipped DeepLabv3+ (or the given checkpoint) flies one stream per weather (clean, and each
corruption at severities 1, 3 and 5) over the first 6 scenes (--quick: 2) of the synthetic
validation split, all four cells of each, adapting without peers as a follower does. For every
capture it takes the statistics it would share and their distance from the source statistics
(`adapt.gate.BnGate.distance`). Beside the honest distances: those of the attacks of the
evaluation's byzantine table (`extreme`, `sign-flip`) built from the same honest statistics.

The gate's bound `adapt.gate.PLAUSIBLE_DISTANCE` is `BOUND_FACTOR` times the largest honest
distance this suite measured; the suite checks that the shipped bound still lies at or above
that product.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from bench.harness import FigureMismatch, Options, markdown_table
from skyseg_edge.adapt.gate import PLAUSIBLE_DISTANCE, BnGate
from skyseg_edge.data import CORRUPTIONS
from skyseg_edge.evaluation.byzantine import byzantine_statistics
from skyseg_edge.models import DEFAULT_WEIGHTS, load_checkpoint
from skyseg_edge.pipeline import FollowerModel, follower_step
from skyseg_edge.world import Weather, World

NAME = "bn_gate"
TITLE = "BN gate: distance of honest and attacked statistics from the source statistics"

SCENES = 6
QUICK_SCENES = 2
SEVERITIES = (1, 3, 5)
#: The bound is this many times the largest honest distance measured on validation.
BOUND_FACTOR = 4.0
ATTACKS = ("extreme", "sign-flip")


def weathers() -> list[Weather]:
    return [Weather()] + [Weather(corruption, severity) for corruption in CORRUPTIONS for severity in SEVERITIES]


def weather_distances(checkpoint, weather: Weather, scenes: int) -> dict[str, list[float]]:
    """Distances of the honest statistics of one weather's stream, and of each attack's."""
    follower = FollowerModel(copy.deepcopy(checkpoint))
    gate = BnGate.of_adaptation(follower.bn)
    world = World("synthetic", "val", weather=weather)
    distances: dict[str, list[float]] = {"honest": [], **{attack: [] for attack in ATTACKS}}
    for scene in range(scenes):
        for cell in world.cells(scene):
            image = world.follower_image(scene, world.box_over_the_wire(scene, cell))
            statistics = follower_step(follower, image).statistics
            for kind in distances:
                shared = statistics if kind == "honest" else byzantine_statistics(kind)(statistics)
                distances[kind].append(gate.distance(shared.means, shared.variances))
    return distances


def measure(options: Options) -> dict:
    torch.set_num_threads(options.threads)
    weights = options.follower_weights or str(DEFAULT_WEIGHTS["follower"])
    checkpoint = load_checkpoint(weights)
    scenes = QUICK_SCENES if options.quick else SCENES
    rows = {}
    for weather in weathers():
        name = weather.corruption if weather.corruption == "clean" else f"{weather.corruption}-{weather.severity}"
        distances = weather_distances(checkpoint, weather, scenes)
        rows[name] = {kind: {"max": max(values), "min": min(values), "median": float(np.median(values))}
                      for kind, values in distances.items()}
    largest = max(row["honest"]["max"] for row in rows.values())
    result = {"weights": weights, "scenes": scenes, "captures_per_weather": 4 * scenes, "distances": rows,
              "largest_honest": largest, "bound_factor": BOUND_FACTOR, "shipped_bound": PLAUSIBLE_DISTANCE}
    if PLAUSIBLE_DISTANCE < BOUND_FACTOR * largest:
        raise FigureMismatch(f"the gate's bound {PLAUSIBLE_DISTANCE} lies below {BOUND_FACTOR} x the largest "
                             f"honest distance {largest:.3f}", result)
    return result


def markdown(result: dict) -> str:
    header = ["weather", "honest median", "honest max", *(f"{attack} min" for attack in ATTACKS)]
    rows = [[name, f"{row['honest']['median']:.3f}", f"{row['honest']['max']:.3f}",
             *(f"{row[attack]['min']:.3g}" for attack in ATTACKS)] for name, row in result["distances"].items()]
    return (markdown_table(header, rows, right=set(range(1, len(header))))
            + f"\n\nLargest honest distance {result['largest_honest']:.3f}; the shipped bound "
              f"{result['shipped_bound']} ({result['bound_factor']:g} x the largest: "
              f"{result['bound_factor'] * result['largest_honest']:.3f}).")
