"""Training the swarm's models on a data set's training split (`TrainConfig.dataset`, an
`open_dataset` spec: the synthetic scenes by default, SDD or FloodNet folders).

Roles (what each UAV runs, `ROLES`):
- `leader`: SegFormer-B1 on leader views (the whole scene at the data set camera's leader size,
  600x400 for the synthetic scenes and SDD, 400x300 for FloodNet);
- `follower`: DeepLabv3+ / MobileNetV2 on follower views (one cell of the 2x2 grid at the
  follower size);
- `follower-segformer`: SegFormer-B1 on follower views (the paper's Seg_* fusion variants).

The classes are the data set's (10 for the synthetic scenes and FloodNet, 23 for SDD). Models
start from scratch, or from pretrained weights (`TrainConfig.init`, `models.pretrained`): a
transformers SegFormer / MiT folder for the SegFormer roles, torchvision's MobileNetV2 ImageNet
file for the DeepLabv3+ backbone.

A model trained on follower views has the ground detail of a single high-cost UAV that sees the
whole scene at 1200x800, so the single-UAV baselines of the evaluation are these models run on
the 1200x800 view.

Training is AdamW with linear warm-up and polynomial decay, cross-entropy with mildly balanced
class weights (small classes such as vehicle and pool count in the mIoU as much as grass), on
random augmented crops. Every `checkpoint_every` steps the whole state (weights, optimiser,
random generators, history) goes to `work_dir/state.pt`, and `resume=True` carries on from it
exactly. After training, a pass over training views records the LN / BN source statistics that
test-time adaptation starts from; they are stored in the fp16 checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from skyseg_edge.adapt import record_bn_statistics, record_ln_statistics
from skyseg_edge.atomic import atomic_path
from skyseg_edge.data import open_dataset
from skyseg_edge.data.classes import IGNORE_INDEX
from skyseg_edge.metrics import ConfusionAccumulator
from skyseg_edge.models import create, family, image_to_tensor, save_checkpoint, shipped_weights
from skyseg_edge.models.pretrained import init_from_pretrained
from skyseg_edge.progress import Progress
from skyseg_edge.training.augment import AugmentConfig, augment
from skyseg_edge.training.views import ViewSet, build_views

#: role -> (model name, view kind)
ROLES: dict[str, tuple[str, str]] = {
    "leader": ("segformer-b1", "leader"),
    "follower": ("deeplabv3plus-mobilenetv2", "follower"),
    "follower-segformer": ("segformer-b1", "follower"),
}

#: Class-weight exponent and bounds: w_c = clip((median_freq / freq_c) ** 0.5, 0.5, 4).
CLASS_WEIGHT_POWER = 0.5
CLASS_WEIGHT_BOUNDS = (0.5, 4.0)


@dataclass(frozen=True)
class TrainConfig:
    role: str = "leader"
    steps: int = 3000
    batch_size: int = 8
    crop_hw: tuple[int, int] = (256, 256)
    lr: float = 6e-4
    weight_decay: float = 0.01
    warmup_steps: int = 150
    seed: int = 0
    train_scenes: int = 600
    val_scenes: int = 24
    stats_views: int = 64
    val_every: int = 250
    checkpoint_every: int = 100
    threads: int = 2
    dataset: str = "synthetic"
    #: Pretrained start: a transformers SegFormer / MiT folder or torchvision's MobileNetV2 file ("": from scratch).
    init: str = ""
    cache_dir: str = ".cache/views"
    work_dir: str = ".cache/train"
    out: str = ""

    @property
    def model_name(self) -> str:
        return ROLES[self.role][0]

    @property
    def view_kind(self) -> str:
        return ROLES[self.role][1]

    @property
    def output_path(self) -> Path:
        return Path(self.out) if self.out else shipped_weights(self.role, self.dataset)

    @property
    def state_path(self) -> Path:
        return Path(self.work_dir) / self.role / "state.pt"


@dataclass
class TrainState:
    step: int = 0
    history: list[dict] = field(default_factory=list)
    train_time_s: float = 0.0


def class_weights(labels: np.ndarray, num_classes: int, sample_views: int = 64) -> torch.Tensor:
    """Mildly balanced cross-entropy weights from the label frequencies of some training views."""
    counts = np.bincount(np.asarray(labels[:sample_views]).reshape(-1), minlength=256)[:num_classes].astype(np.float64)
    frequency = counts / max(counts.sum(), 1.0)
    present = frequency > 0
    median = np.median(frequency[present]) if present.any() else 1.0
    weights = np.ones(num_classes)
    weights[present] = (median / frequency[present]) ** CLASS_WEIGHT_POWER
    return torch.tensor(np.clip(weights, *CLASS_WEIGHT_BOUNDS), dtype=torch.float32)


def learning_rate(step: int, config: TrainConfig) -> float:
    """Linear warm-up, then polynomial (power 1) decay to zero at `steps`."""
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    remaining = (config.steps - step) / max(config.steps - config.warmup_steps, 1)
    return config.lr * max(remaining, 0.0)


def training_loss(model: torch.nn.Module, images: torch.Tensor, labels: torch.Tensor,
                  weights: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the logits upsampled to the label size."""
    logits = model(images).logits
    logits = F.interpolate(logits, size=labels.shape[-2:], mode="bilinear", align_corners=False)
    return F.cross_entropy(logits, labels, weight=weights, ignore_index=IGNORE_INDEX)


def evaluate_views(model: torch.nn.Module, views: ViewSet, num_classes: int) -> ConfusionAccumulator:
    """Full-view inference at batch 1; the logits are upsampled to the label size."""
    model.eval()
    confusion = ConfusionAccumulator(num_classes)
    with torch.inference_mode():
        for image, labels in zip(views.images, views.labels):
            logits = model(image_to_tensor(np.asarray(image))).logits
            logits = F.interpolate(logits, size=labels.shape, mode="bilinear", align_corners=False)
            confusion.add(logits[0].argmax(dim=0).numpy(), np.asarray(labels))
    return confusion


def source_statistics(model: torch.nn.Module, images) -> dict[str, torch.Tensor]:
    """The LN (SegFormer) or BN (DeepLabv3+) source statistics that adaptation starts from, over
    `images` (N, H, W, 3) uint8 views at batch 1 (`adapt.record_*_statistics`)."""
    batches = (image_to_tensor(np.asarray(image)) for image in images)
    return (record_ln_statistics(model, batches) if family(model.name) == "segformer"
            else record_bn_statistics(model, batches))


def _batch(views: ViewSet, indices: np.ndarray, augment_config: AugmentConfig,
           rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    samples = [augment(views.images[i], views.labels[i], augment_config, rng) for i in indices]
    images = image_to_tensor(np.stack([image for image, _ in samples]))
    labels = torch.from_numpy(np.stack([label for _, label in samples]).astype(np.int64))
    return images, labels


def _save_state(path: Path, model, optimizer, rng: np.random.Generator, state: TrainState, config: TrainConfig) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as partial:
        torch.save({
            "config": dataclasses.asdict(config),
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "numpy_rng": rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "step": state.step,
            "history": state.history,
            "train_time_s": state.train_time_s,
        }, partial)


def _load_state(path: Path, model, optimizer, rng: np.random.Generator, config: TrainConfig) -> TrainState:
    saved = torch.load(path, map_location="cpu", weights_only=False)
    saved_config = {k: v for k, v in saved["config"].items() if k not in ("out", "steps", "threads")}
    wanted = {k: v for k, v in dataclasses.asdict(config).items() if k not in ("out", "steps", "threads")}
    saved_config["crop_hw"] = tuple(saved_config["crop_hw"])
    if saved_config != wanted:
        changed = sorted(k for k in wanted if saved_config.get(k) != wanted[k])
        raise ValueError(f"cannot resume {path}: the configuration differs in {', '.join(changed)}")
    model.load_state_dict(saved["model"])
    optimizer.load_state_dict(saved["optimizer"])
    rng.bit_generator.state = saved["numpy_rng"]
    torch.set_rng_state(saved["torch_rng"])
    return TrainState(step=saved["step"], history=saved["history"], train_time_s=saved["train_time_s"])


def train(config: TrainConfig, *, resume: bool = False, show_progress: bool = True, command: str = "") -> dict:
    """Train one role's model and write its fp16 checkpoint; returns the training summary."""
    if config.role not in ROLES:
        raise ValueError(f"unknown role {config.role!r}; valid: {', '.join(ROLES)}")
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    # Classes and cameras are the data set's: SDD's 23 classes at 600x400, FloodNet's 10 at 400x300, ...
    train_data, val_data = open_dataset(config.dataset, "train"), open_dataset(config.dataset, "val")
    if val_data.class_names != train_data.class_names:
        raise ValueError(f"{config.dataset}: the val split has other classes than the train split")
    train_scenes, val_scenes = min(config.train_scenes, len(train_data)), min(config.val_scenes, len(val_data))
    if not train_scenes or not val_scenes:
        raise ValueError(f"{config.dataset} has {len(train_data)} usable train and {len(val_data)} val scenes; "
                         "training needs at least one of each")
    class_names = tuple(train_data.class_names)
    num_classes = len(class_names)
    model = create(config.model_name, num_classes)
    # Before the views are rendered: pretrained weights that do not fit fail at once.
    init = init_from_pretrained(model, config.init) if config.init else None
    setup = train_data.camera
    train_views = build_views(config.view_kind, "train", train_scenes, dataset=config.dataset,
                              setup=setup, cache_dir=config.cache_dir, show_progress=show_progress)
    val_views = build_views(config.view_kind, "val", val_scenes, dataset=config.dataset,
                            setup=setup, cache_dir=config.cache_dir, show_progress=show_progress)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    weights = class_weights(train_views.labels, num_classes)
    augment_config = AugmentConfig(crop_hw=config.crop_hw)

    state = TrainState()
    if resume and config.state_path.exists():
        state = _load_state(config.state_path, model, optimizer, rng, config)

    loss_ema = math.nan
    with Progress(config.steps, f"training {config.role}", initial=state.step, enabled=show_progress) as bar:
        while state.step < config.steps:
            started = time.perf_counter()
            model.train()
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(state.step, config)
            indices = rng.integers(0, len(train_views), config.batch_size)
            images, labels = _batch(train_views, indices, augment_config, rng)
            loss = training_loss(model, images, labels, weights)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimizer.step()
            state.step += 1
            state.train_time_s += time.perf_counter() - started
            loss_value = loss.item()
            loss_ema = loss_value if math.isnan(loss_ema) else 0.95 * loss_ema + 0.05 * loss_value
            record = {"step": state.step, "loss": loss_value}
            if state.step % config.val_every == 0 or state.step == config.steps:
                record["val_miou"] = evaluate_views(model, val_views, num_classes).miou()
                bar.set(val_miou=round(100 * record["val_miou"], 2))
            state.history.append(record)
            bar.update(1, loss=round(loss_ema, 4))
            if state.step % config.checkpoint_every == 0 or state.step == config.steps:
                _save_state(config.state_path, model, optimizer, rng, state, config)

    confusion = evaluate_views(model, val_views, num_classes)
    per_class = {name: (None if math.isnan(iou) else round(100 * float(iou), 2))
                 for name, iou in zip(class_names, confusion.per_class())}
    norm_stats = source_statistics(model, train_views.images[: config.stats_views])
    summary = {
        "role": config.role,
        "model": config.model_name,
        "views": config.view_kind,
        "dataset": config.dataset,
        "camera": {"leader_hw": list(setup.leader_hw), "follower_hw": list(setup.follower_hw),
                   "fused_hw": list(setup.fused_hw), "grid": list(setup.grid)},
        "train_scenes": train_scenes,
        "val_scenes": val_scenes,
        "init": init,
        "config": dataclasses.asdict(config),
        "steps": state.step,
        "train_time_s": round(state.train_time_s, 1),
        "val_miou": round(100 * confusion.miou(), 2),
        "val_iou_per_class": per_class,
        "command": command,
        "torch": str(torch.__version__),
    }
    config.output_path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(config.output_path, model, class_names=class_names, training=summary, norm_stats=norm_stats)
    (Path(config.work_dir) / config.role / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
