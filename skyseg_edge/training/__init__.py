"""Training the swarm's models and recording their source statistics."""

from skyseg_edge.training.trainer import ROLES, TrainConfig, train

__all__ = ["ROLES", "TrainConfig", "train"]
