"""Cross-device BN adaptation on the followers (paper, section "Cross-device TTA").

Each follower adapts with batch size 1. Per BN layer and channel it takes the local batch mean
and variance over H x W of its input, averages them with the latest statistics received from its
peers (the memory bank), and folds that into its running statistics (RoTTA's robust-BN rule):

    running = (1 - alpha) * running + alpha * aggregate(local, peer_1, ..., peer_m)

and normalises the input with the updated running statistics. `aggregate` is the paper's plain
mean (`mean`) or the coordinate-wise median (`median`, `aggregate_statistics`): per channel, the
middle value of the n contributions (the mean of the two middle ones when n is even), taken for
the means and the variances separately. One peer whose statistics are wrong, however far, moves a
median of three or more contributions at most to the next honest value; a mean of n it moves by
1/n of its error. With two contributions the median is their mean: one faulty peer of two
cannot be outvoted. On honest validation data the median cost 0.30 mIoU points on clean data
and 0.56 on the corrupted mean at L-3F, so the paper's mean is a mission's default
(docs/algorithms.md); under a follower sharing extreme statistics it held (docs/evaluation.md). The running statistics start
from the source statistics recorded on training data (per-image statistics, as the test stream
measures them).

Normalisation follows the shift of the running statistics from the source ones, applied to the
layer's trained statistics (as LN adaptation re-standardises from test to source statistics):

    mean_norm = trained_mean + (running_mean - source_mean)
    var_norm  = (trained_var + eps) * (running_var + eps) / (source_var + eps) - eps

While the running statistics equal the source ones the layer is the trained layer exactly.
Normalising with the per-image source statistics themselves is not: they differ from the
trained statistics (batch statistics of augmented training crops) by up to 6x in the variance
of some depthwise layers, and through 60 layers that took the shipped follower from 82.3% to
15.2% mIoU on 48 validation views with adaptation frozen (docs/algorithms.md). Without
recorded source statistics, source = trained and this is RoTTA's rule as written.

Timing: peer statistics of frame t arrive while frame t is computed; they enter the bank and
are used from frame t + 1 (`PeerStatsBank.for_frame`), so the result path never waits for peers.

A layer whose input is a 1x1 map (the ASPP image-pooling branch at batch size 1) has no
spatial statistics: it keeps normalising with its running statistics and never updates them;
its channels still travel in the payload (its running statistics), so the layout stays the
model's full BN layout (60 layers, 17,872 channels for the paper's DeepLabv3+).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from skyseg_edge.adapt.source_stats import DEFAULT_ALPHA, record_source_statistics, spatial_channel_stats
from skyseg_edge.adapt.swap import replace_module
from skyseg_edge.config import BN_AGGREGATIONS, DEFAULT_BN_AGGREGATION
from skyseg_edge.models import BnLayout, bn_layout
from skyseg_edge.protocol import BnStats

#: Largest finite float16; statistics beyond it cannot travel in the fp16 payload.
FLOAT16_MAX = float(np.finfo(np.float16).max)


def aggregate_statistics(values: torch.Tensor, rule: str) -> torch.Tensor:
    """Combine n contributions of per-channel statistics, values (n, C), into (C,).

    mean: their mean. median: per channel, the middle value; for even n the mean of the two
    middle ones (so two contributions give their mean, where `torch.median` would take the lower).
    """
    if rule == "mean":
        return values.mean(dim=0)
    if rule == "median":
        ordered = values.sort(dim=0).values
        middle = values.shape[0] // 2
        if values.shape[0] % 2:
            return ordered[middle]
        return (ordered[middle - 1] + ordered[middle]) / 2
    raise ValueError(f"unknown BN aggregation {rule!r}; choose one of {', '.join(BN_AGGREGATIONS)}")


@dataclass(frozen=True)
class BnStatistics:
    """One model's BN statistics in its fixed layer order: the BN-stat payload.

    means, variances: float16 (C,), C = the layout's total channels.
    """

    means: np.ndarray
    variances: np.ndarray
    fingerprint: str

    @property
    def data_bytes(self) -> int:
        return self.means.nbytes + self.variances.nbytes

    def to_message(self, frame_id: int, sender_id: int) -> BnStats:
        """The BN-stat message that carries these statistics of `frame_id` from follower `sender_id`."""
        return BnStats(frame_id=frame_id, sender_id=sender_id, layout_fingerprint=self.fingerprint,
                       means=self.means, variances=self.variances)

    @classmethod
    def from_message(cls, message: BnStats) -> BnStatistics:
        return cls(message.means, message.variances, message.layout_fingerprint)


class RobustBatchNorm2d(nn.BatchNorm2d):
    """BatchNorm2d for batch size 1 at test time with cross-device averaging.

    Shares the parameters of the layer it replaces; `running_mean` / `running_var` hold the
    adapted statistics. Set `peer_statistics` before a forward to include peers in the update;
    `aggregation` (one of `BN_AGGREGATIONS`) says how they are combined with the local ones.
    """

    def __init__(self, batch_norm: nn.BatchNorm2d, source_mean: torch.Tensor, source_var: torch.Tensor,
                 alpha: float = DEFAULT_ALPHA, aggregation: str = DEFAULT_BN_AGGREGATION):
        super().__init__(batch_norm.num_features, eps=batch_norm.eps, affine=batch_norm.affine,
                         track_running_stats=True)
        if batch_norm.affine:
            self.weight = batch_norm.weight
            self.bias = batch_norm.bias
        if aggregation not in BN_AGGREGATIONS:
            raise ValueError(f"unknown BN aggregation {aggregation!r}; choose one of {', '.join(BN_AGGREGATIONS)}")
        self.alpha = alpha
        self.aggregation = aggregation
        self.adapting = True
        self.register_buffer("source_mean", source_mean.detach().float().clone(), persistent=False)
        self.register_buffer("source_var", source_var.detach().float().clone(), persistent=False)
        self.register_buffer("trained_mean", batch_norm.running_mean.detach().float().clone(), persistent=False)
        self.register_buffer("trained_var", batch_norm.running_var.detach().float().clone(), persistent=False)
        self.running_mean.copy_(self.source_mean)
        self.running_var.copy_(self.source_var)
        self.peer_statistics: list[tuple[torch.Tensor, torch.Tensor]] = []
        self.local_mean = self.source_mean.clone()
        self.local_var = self.source_var.clone()

    def reset(self) -> None:
        self.running_mean.copy_(self.source_mean)
        self.running_var.copy_(self.source_var)
        self.peer_statistics = []

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.adapting and x.shape[2] * x.shape[3] > 1:
            var, mean = torch.var_mean(x.float(), dim=(0, 2, 3), unbiased=False)
            self.local_mean, self.local_var = mean, var
            means = torch.stack([mean] + [peer_mean for peer_mean, _ in self.peer_statistics])
            variances = torch.stack([var] + [peer_var for _, peer_var in self.peer_statistics])
            self.running_mean.mul_(1.0 - self.alpha).add_(aggregate_statistics(means, self.aggregation),
                                                          alpha=self.alpha)
            self.running_var.mul_(1.0 - self.alpha).add_(aggregate_statistics(variances, self.aggregation),
                                                         alpha=self.alpha)
        else:
            self.local_mean, self.local_var = self.running_mean.clone(), self.running_var.clone()
        mean, var = self.normalisation_statistics()
        return F.batch_norm(x, mean.to(x.dtype), var.to(x.dtype), self.weight, self.bias, False, 0.0, self.eps)

    def normalisation_statistics(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, var) the input is normalised with: the trained statistics moved as the running
        statistics moved from the source ones."""
        mean = self.trained_mean + (self.running_mean - self.source_mean)
        ratio = (self.running_var + self.eps) / (self.source_var + self.eps)
        var = ((self.trained_var + self.eps) * ratio - self.eps).clamp_min(0.0)
        return mean, var


class CrossDeviceBnAdaptation:
    """A follower model's robust BN layers in the model's fixed BN layout order."""

    def __init__(self, layers: Sequence[RobustBatchNorm2d], layout: BnLayout):
        if tuple(layer.num_features for layer in layers) != tuple(layout.channels):
            raise ValueError("robust BN layers do not match the BN layout")
        self.layers = list(layers)
        self.layout = layout
        self._splits = np.cumsum(layout.channels)[:-1]

    def set_adapting(self, adapting: bool) -> None:
        for layer in self.layers:
            layer.adapting = adapting

    def reset(self) -> None:
        for layer in self.layers:
            layer.reset()

    def local_statistics(self) -> BnStatistics:
        """The statistics of the last forward, as fp16, for the peers."""
        means = torch.cat([layer.local_mean for layer in self.layers]).cpu().numpy()
        variances = torch.cat([layer.local_var for layer in self.layers]).cpu().numpy()
        return BnStatistics(
            means=np.clip(means, -FLOAT16_MAX, FLOAT16_MAX).astype(np.float16),
            variances=np.clip(variances, 0.0, FLOAT16_MAX).astype(np.float16),
            fingerprint=self.layout.fingerprint,
        )

    def running_statistics(self) -> tuple[np.ndarray, np.ndarray]:
        """The adapted running statistics, fp32 (C,) each, in layout order."""
        means = torch.cat([layer.running_mean for layer in self.layers]).cpu().numpy().copy()
        variances = torch.cat([layer.running_var for layer in self.layers]).cpu().numpy().copy()
        return means, variances

    def source_statistics(self) -> tuple[np.ndarray, np.ndarray]:
        """The source statistics adaptation starts from, fp32 (C,) each, in layout order."""
        means = torch.cat([layer.source_mean for layer in self.layers]).cpu().numpy().copy()
        variances = torch.cat([layer.source_var for layer in self.layers]).cpu().numpy().copy()
        return means, variances

    def use_peer_statistics(self, peers: Sequence[BnStatistics]) -> None:
        """Statistics of the peers for the next forward (replacing the previous ones)."""
        per_layer: list[list[tuple[torch.Tensor, torch.Tensor]]] = [[] for _ in self.layers]
        for peer in peers:
            if peer.fingerprint != self.layout.fingerprint or peer.means.shape != (self.layout.total_channels,):
                raise ValueError(
                    f"peer BN statistics with layout {peer.fingerprint} ({peer.means.shape[0]} channels) "
                    f"do not fit this model's layout {self.layout.fingerprint} ({self.layout.total_channels})"
                )
            means = np.split(peer.means.astype(np.float32), self._splits)
            variances = np.split(peer.variances.astype(np.float32), self._splits)
            for slot, layer, mean, var in zip(per_layer, self.layers, means, variances):
                device = layer.running_mean.device  # where the model runs (`--torch-device`)
                slot.append((torch.from_numpy(mean).to(device), torch.from_numpy(var).to(device)))
        for layer, stats in zip(self.layers, per_layer):
            layer.peer_statistics = stats


@dataclass(frozen=True)
class _BankEntry:
    frame_id: int
    statistics: BnStatistics


class PeerStatsBank:
    """The memory bank: recent BN statistics received from each peer (thread-safe).

    max_age_frames: statistics of frame f are usable for frames f + 1 .. f + max_age_frames.
    Each peer keeps its `history` latest arrivals (not its highest frame ids), so statistics of
    a frame far ahead, real or not, leave the bank after `history` newer ones.
    """

    def __init__(self, max_age_frames: int = 1, history: int = 4):
        if max_age_frames < 1:
            raise ValueError("max_age_frames must be at least 1")
        self.max_age_frames = max_age_frames
        self.history = max(history, max_age_frames + 1)
        self._entries: dict[int, list[_BankEntry]] = {}
        self._lock = threading.Lock()

    def put(self, peer_id: int, frame_id: int, statistics: BnStatistics) -> None:
        with self._lock:
            entries = [e for e in self._entries.get(peer_id, []) if e.frame_id != frame_id]
            entries.append(_BankEntry(frame_id, statistics))
            self._entries[peer_id] = entries[-self.history:]

    def clear(self) -> None:
        """Forget every peer's statistics (a new mission starts)."""
        with self._lock:
            self._entries.clear()

    def has(self, peer_id: int, frame_id: int) -> bool:
        with self._lock:
            return any(e.frame_id == frame_id for e in self._entries.get(peer_id, []))

    def for_frame(self, frame_id: int) -> list[tuple[int, BnStatistics]]:
        """Per peer (by id), its newest statistics of a frame in [frame_id - max_age, frame_id)."""
        usable = []
        with self._lock:
            for peer_id in sorted(self._entries):
                candidates = [e for e in self._entries[peer_id]
                              if frame_id - self.max_age_frames <= e.frame_id < frame_id]
                if candidates:
                    usable.append((peer_id, max(candidates, key=lambda e: e.frame_id).statistics))
        return usable


def adapt_batch_norms(model: nn.Module, source_stats: Mapping[str, torch.Tensor] | None = None,
                      alpha: float = DEFAULT_ALPHA, aggregation: str = DEFAULT_BN_AGGREGATION) -> CrossDeviceBnAdaptation:
    """Swap every BatchNorm2d of `model` for a RobustBatchNorm2d, in place, in layout order.

    aggregation: how each layer combines its local statistics with its peers' (`BN_AGGREGATIONS`).

    source_stats: "<name>.mean" / "<name>.var" per layer from `record_bn_statistics`; a layer
    without them (the 1x1 pooling branch) starts from its own trained running statistics.
    """
    layout = bn_layout(model)
    layers = []
    for name in layout.names:
        module = model.get_submodule(name)
        stats = source_stats or {}
        mean = stats.get(f"{name}.mean", module.running_mean)
        var = stats.get(f"{name}.var", module.running_var)
        layer = RobustBatchNorm2d(module, mean, var, alpha=alpha, aggregation=aggregation)
        replace_module(model, name, layer)
        layers.append(layer)
    return CrossDeviceBnAdaptation(layers, layout)


def record_bn_statistics(model: nn.Module, batches: Iterable[torch.Tensor]) -> dict[str, torch.Tensor]:
    """Per-image (batch size 1) source statistics of every BatchNorm2d input."""
    return record_source_statistics(model, nn.BatchNorm2d, spatial_channel_stats, batches)
