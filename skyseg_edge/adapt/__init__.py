"""Test-time adaptation: LN adaptation on the leader, cross-device BN adaptation on followers.

Both are norm layers that carry their source statistics and their EMA rule (RoTTA's robust-BN
idea), swapped into a model by one function: `adapt_layer_norms(model, ...)` and
`adapt_batch_norms(model, ...)`.
"""

from skyseg_edge.adapt.bn import (
    BnStatistics,
    CrossDeviceBnAdaptation,
    PeerStatsBank,
    RobustBatchNorm2d,
    adapt_batch_norms,
    aggregate_statistics,
    record_bn_statistics,
)
from skyseg_edge.adapt.ln import (
    AdaptiveLayerNorm,
    LnAdaptation,
    adapt_layer_norms,
    record_ln_statistics,
)
from skyseg_edge.adapt.source_stats import DEFAULT_ALPHA

__all__ = [
    "DEFAULT_ALPHA",
    "AdaptiveLayerNorm",
    "BnStatistics",
    "CrossDeviceBnAdaptation",
    "LnAdaptation",
    "PeerStatsBank",
    "RobustBatchNorm2d",
    "adapt_batch_norms",
    "adapt_layer_norms",
    "aggregate_statistics",
    "record_bn_statistics",
    "record_ln_statistics",
]
