"""Training the swarm's models and recording their source statistics."""

from skyseg_edge.training.trainer import DEFAULT_WEIGHTS, ROLES, TrainConfig, train

__all__ = ["DEFAULT_WEIGHTS", "ROLES", "TrainConfig", "train"]
