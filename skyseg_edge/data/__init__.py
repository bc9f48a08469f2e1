"""Data: procedural aerial scenes, classes and palettes, geo-reference, UAV cameras, weather
corruptions, and loaders for the real Semantic Drone Dataset and FloodNet folders.

See docs/data.md for the generator, the splits, the cameras and the measurements.
"""

from skyseg_edge.data.cameras import (
    PAPER_CAMERAS,
    CameraSetup,
    box_to_fused,
    follower_capture,
    follower_labels,
    fused_ground_truth,
    leader_capture,
    leader_labels,
    resize_labels,
    selection_cells,
)
from skyseg_edge.data.classes import FLOODNET_CLASSES, IGNORE_INDEX, SDD_CLASSES, colorize, palette
from skyseg_edge.data.corruptions import CLEAN, CORRUPTIONS, SEVERITIES, WEATHERS, corrupt
from skyseg_edge.data.datasets import SPLITS, Dataset, DatasetError, open_dataset
from skyseg_edge.data.geo import Box, GeoReference
from skyseg_edge.data.scenes import DEFAULT_SCENE_HW, SCENE_GSD_M, Scene, generate_scene

__all__ = [
    "CLEAN",
    "CORRUPTIONS",
    "WEATHERS",
    "DEFAULT_SCENE_HW",
    "FLOODNET_CLASSES",
    "IGNORE_INDEX",
    "SCENE_GSD_M",
    "SDD_CLASSES",
    "SEVERITIES",
    "SPLITS",
    "Box",
    "CameraSetup",
    "PAPER_CAMERAS",
    "Dataset",
    "DatasetError",
    "GeoReference",
    "Scene",
    "box_to_fused",
    "colorize",
    "corrupt",
    "follower_capture",
    "follower_labels",
    "fused_ground_truth",
    "generate_scene",
    "leader_capture",
    "leader_labels",
    "open_dataset",
    "palette",
    "resize_labels",
    "selection_cells",
]
