"""The checkpoints shipped with the package (package data under skyseg_edge/weights/).

Every command that loads a model defaults to the shipped checkpoint of its role for the mission's
data set (`shipped_weights`); `skyseg-edge train ROLE [--dataset districts]` writes it. As in the
paper, which trains one set of models per data set, a generated world other than the suburban one
flies checkpoints trained on it, in a folder of the world's name.
"""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"

#: The shipped checkpoint of each role (the roles of `training.ROLES`).
DEFAULT_WEIGHTS: dict[str, Path] = {
    "leader": WEIGHTS_DIR / "leader-segformer-b1.pt",
    "follower": WEIGHTS_DIR / "follower-deeplabv3plus-mobilenetv2.pt",
    "follower-segformer": WEIGHTS_DIR / "follower-segformer-b1.pt",
}

#: Data set kinds (specs' first part) with checkpoints of their own under `WEIGHTS_DIR / kind`.
WORLD_WEIGHTS = ("districts",)


def ships_weights_for(dataset: str) -> bool:
    """Whether the shipped checkpoints of `dataset` (a data set spec) were trained on it: the
    suburban world's and those of `WORLD_WEIGHTS`; SDD and FloodNet have none."""
    return dataset.partition(":")[0] in ("synthetic", *WORLD_WEIGHTS)


def shipped_weights(role: str, dataset: str = "synthetic") -> Path:
    """The shipped checkpoint a role flies over `dataset` (a data set spec): its world's own
    where it has one (`WORLD_WEIGHTS`), else `DEFAULT_WEIGHTS`."""
    kind = dataset.partition(":")[0]
    if kind in WORLD_WEIGHTS:
        return WEIGHTS_DIR / kind / DEFAULT_WEIGHTS[role].name
    return DEFAULT_WEIGHTS[role]
