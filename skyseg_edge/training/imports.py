"""A transformers SegFormer checkpoint folder made into a project checkpoint the nodes fly.

`import_hf_segformer(directory, output, ...)`:
1. reads the folder (`models.pretrained.read_hf_segformer`: config.json + model.safetensors or
   pytorch_model.bin, a `SegformerForSemanticSegmentation` with its decode head; the config must
   describe one of the project's SegFormers) and loads every tensor into that model with
   `strict=True`: the project's state-dict names are transformers' checkpoint names;
2. records the LayerNorm source statistics that test-time adaptation starts from, exactly as
   training does (`trainer.source_statistics`), over a stated set of images: the first
   `stats_views` views of a data set split, as the role's camera sees them (`views.scene_views`);
3. writes the fp16 checkpoint (`models.save_checkpoint`) with the class names of the config's
   `id2label` and, under `training`, where the weights and the statistics came from.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from skyseg_edge.data import open_dataset
from skyseg_edge.models import create, save_checkpoint
from skyseg_edge.models.pretrained import PretrainedError, read_hf_segformer
from skyseg_edge.training.trainer import TrainConfig, source_statistics
from skyseg_edge.training.views import VIEW_KINDS, scene_views

#: Views the statistics are taken over unless stated otherwise: as many as training uses.
DEFAULT_STATS_VIEWS = TrainConfig.stats_views


def stats_views(spec: str, split: str, kind: str, count: int) -> np.ndarray:
    """The first `count` views of a data set split as the `kind` camera sees them, (N, H, W, 3) uint8."""
    if kind not in VIEW_KINDS:
        raise ValueError(f"unknown view kind {kind!r}; valid: {', '.join(VIEW_KINDS)}")
    dataset = open_dataset(spec, split)
    views: list[np.ndarray] = []
    for scene in dataset:
        views.extend(scene_views(scene, kind, dataset.camera)[0])
        if len(views) >= count:
            break
    if not views:
        raise ValueError(f"the {split} split of {spec} has no usable scene to take statistics over")
    return np.stack(views[:count])


def import_hf_segformer(directory: str | os.PathLike[str], output: str | os.PathLike[str], *,
                        dataset: str = "synthetic", split: str = "train", views: str = "leader",
                        count: int = DEFAULT_STATS_VIEWS, command: str = "") -> dict:
    """Write the project checkpoint of a transformers SegFormer folder; returns its `training` record."""
    read = read_hf_segformer(directory)
    if not read.has_decode_head:
        raise PretrainedError(f"{directory} holds a MiT encoder without a decode head: nothing to segment with; "
                              f"train one from it (skyseg-edge train leader --init {directory})")
    model = create(read.model_name, len(read.class_names))
    try:
        model.load_state_dict(read.state_dict, strict=True)
    except RuntimeError as error:
        first = str(error).splitlines()[0]
        raise PretrainedError(f"{directory}: the weights do not fit {read.model_name}: {first}") from None
    images = stats_views(dataset, split, views, count)
    norm_stats = source_statistics(model.eval(), images)
    record = {
        "imported_from": str(Path(directory).resolve()),
        "kind": "transformers SegformerForSemanticSegmentation",
        "model": read.model_name,
        "hf_config": {key: read.config[key] for key in ("architectures", "transformers_version") if key in read.config},
        "norm_stats_from": {"dataset": dataset, "split": split, "views": views, "images": int(len(images)),
                            "image_hw": list(images.shape[1:3])},
        "command": command,
        "torch": str(torch.__version__),
    }
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(output, model, class_names=read.class_names, training=record, norm_stats=norm_stats)
    return record
