"""The checkpoints shipped with the package (package data under skyseg_edge/weights/).

Every command that loads a model defaults to the shipped checkpoint of its role; `skyseg-edge
train ROLE` writes it.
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
