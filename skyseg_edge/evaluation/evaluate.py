"""An evaluation: every run of the tables over a stream of test scenes, once per weather.

Adaptation carries over from frame to frame within one weather's stream, as in flight; every
(run, weather) pair starts from fresh models. Scenes are generated once into a scene cache and
read back for the other weathers.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from typing import Iterable, Mapping

from skyseg_edge.config import MissionConfig
from skyseg_edge.data import CameraSetup
from skyseg_edge.evaluation.matrix import LEADER_ROLE, TABLES, Run, SingleUavRun, Table, runs_of
from skyseg_edge.evaluation.runs import InferenceLog, RunResult, WeatherStream
from skyseg_edge.models import Checkpoint, load_checkpoint
from skyseg_edge.progress import Progress
from skyseg_edge.world import WEATHERS, World, mission_world

#: The paper's corruption severity for SDD-C ("SDD-C uses severity level 5").
PAPER_SDD_SEVERITY = 5


class EvaluationError(ValueError):
    """Settings that cannot be evaluated (too few scenes, checkpoints that do not fit the data)."""


@dataclass(frozen=True)
class EvaluationSettings:
    """What an evaluation flies over: `frames` scenes per weather (`clean` and corruptions, in
    any order).

    camera: "" (the data set's own), or one of `data.PAPER_CAMERAS`; grid: the selection grid.
    onset: the frame from which a corrupted stream's weather sets in (clear before it: a swarm
    flying into weather); gradient: the corruption thickens across each scene from west to east
    (`world.Weather`).
    """

    frames: int
    dataset: str = "synthetic"
    split: str = "test"
    weathers: tuple[str, ...] = WEATHERS
    severity: int = PAPER_SDD_SEVERITY
    seed: int = 0
    scene_cache: str = ""
    camera: str = ""
    grid: tuple[int, int] = (2, 2)
    onset: int = 0
    gradient: bool = False

    def mission(self, weather: str, scene_cache: str) -> MissionConfig:
        return MissionConfig(dataset=self.dataset, split=self.split, corruption=weather, severity=self.severity,
                             seed=self.seed, scene_cache=scene_cache, camera=self.camera, grid=self.grid)

    def world(self, weather: str, scene_cache: str) -> World:
        """The world of one weather's stream (frame f shows scene f)."""
        return mission_world(self.mission(weather, scene_cache), onset_scene=self.onset, gradient=self.gradient)


@dataclass
class Evaluation:
    """The outcome: per weather, each run's result; the forward passes' wall times; run times."""

    settings: EvaluationSettings
    tables: tuple[Table, ...]
    results: dict[str, dict[Run, RunResult]]
    log: InferenceLog
    setup: CameraSetup
    model_names: dict[str, str]
    elapsed_s: dict[str, float] = field(default_factory=dict)


def roles_needed(runs: Iterable[Run]) -> list[str]:
    """The checkpoint roles the runs use, the leader first."""
    roles = [LEADER_ROLE]
    for run in runs:
        role = run.role if isinstance(run, SingleUavRun) else run.follower_role
        if role not in roles and (isinstance(run, SingleUavRun) or run.followers):
            roles.append(role)
    return roles


def load_checkpoints(paths: Mapping[str, str], roles: list[str]) -> dict[str, Checkpoint]:
    """The roles' checkpoints; all must segment the same classes."""
    checkpoints = {}
    for role in roles:
        try:
            checkpoints[role] = load_checkpoint(paths[role])
        except (OSError, ValueError) as error:
            raise EvaluationError(f"the {role} checkpoint: {error}") from error
    leader = checkpoints[LEADER_ROLE]
    for role, checkpoint in checkpoints.items():
        if checkpoint.class_names != leader.class_names:
            raise EvaluationError(f"the {role} checkpoint {paths[role]} segments other classes than the leader's "
                                  f"({len(checkpoint.class_names)} vs {len(leader.class_names)})")
    return checkpoints


def evaluate(settings: EvaluationSettings, checkpoints: Mapping[str, Checkpoint],
             tables: tuple[Table, ...] = TABLES, *, show_progress: bool = True) -> Evaluation:
    """Fly every run the tables need over `settings.frames` scenes per weather."""
    runs = runs_of(tables)
    log = InferenceLog()
    results: dict[str, dict[Run, RunResult]] = {}
    elapsed_s: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="skyseg-eval-scenes-") as temporary:
        scene_cache = settings.scene_cache or temporary
        worlds = {w: settings.world(w, scene_cache) for w in settings.weathers}
        first = next(iter(worlds.values()))
        if settings.onset >= settings.frames:
            raise EvaluationError(f"the weather sets in at frame {settings.onset}, after the last of the "
                                  f"{settings.frames} frames")
        if settings.frames > len(first):
            raise EvaluationError(f"the {settings.split} split of {settings.dataset} has {len(first)} scenes, "
                                  f"fewer than the {settings.frames} frames asked for")
        leader_classes = checkpoints[LEADER_ROLE].class_names
        if tuple(first.class_names) != tuple(leader_classes):
            raise EvaluationError(f"{settings.dataset} has the classes {', '.join(first.class_names)}; the checkpoints "
                                  f"segment {', '.join(leader_classes)}")
        total = settings.frames * len(worlds)
        with Progress(total, "evaluating", enabled=show_progress) as bar:
            for weather, world in worlds.items():
                start = time.monotonic()
                stream = WeatherStream(world, dict(checkpoints), runs, seed=settings.seed, log=log)
                for frame_id in range(settings.frames):
                    stream.step(frame_id)
                    bar.update(1, weather=weather)
                results[weather] = stream.results()
                elapsed_s[weather] = time.monotonic() - start
    return Evaluation(
        settings=settings,
        tables=tables,
        results=results,
        log=log,
        setup=first.setup,
        model_names={role: checkpoint.model_name for role, checkpoint in checkpoints.items()},
        elapsed_s=elapsed_s,
    )
