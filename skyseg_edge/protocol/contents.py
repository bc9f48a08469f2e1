"""Checks on a decoded message that need the receiver's context or a pass over the arrays.

The message constructors already guarantee types, dtypes and matching shapes; these functions
check sizes against the receiver's limits, value ranges, and the BN layout. Each raises
`ValueError` with what was wrong; `codec.decode` turns it into a `DecodeError`.
"""

from __future__ import annotations

import numpy as np

from skyseg_edge.protocol.messages import BnAggregate, BnStats, PatchRequest, RefinementResult

#: Largest BN vector accepted: 2**20 channels, ~59x the paper's 17,872 (absurd-size guard).
MAX_BN_CHANNELS = 1 << 20


def check_hw(hw: tuple[int, int], name: str, max_hw: tuple[int, int]) -> None:
    if hw[0] > max_hw[0] or hw[1] > max_hw[1]:
        raise ValueError(f"{name} {hw[0]}x{hw[1]} (HxW) exceeds the limit {max_hw[0]}x{max_hw[1]}")


def check_patch_request(request: PatchRequest, *, max_hw: tuple[int, int]) -> None:
    check_hw(request.capture_hw, "capture_hw", max_hw)


def check_result(
    result: RefinementResult,
    *,
    num_classes: int | None,
    max_hw: tuple[int, int],
) -> None:
    """Size within `max_hw`, labels in [0, num_classes) (or >= 0), probabilities in [0, 1]."""
    check_hw(result.hw, "result", max_hw)
    low, high = int(result.labels.min()), int(result.labels.max())
    if low < 0:
        raise ValueError(f"labels contain {low}, below 0")
    if num_classes is not None and high >= num_classes:
        raise ValueError(f"labels contain {high}, outside [0, {num_classes})")
    # min/max propagate NaN, so two reductions find NaN and the range at once.
    p_low, p_high = float(result.probabilities.min()), float(result.probabilities.max())
    if np.isnan(p_low) or np.isnan(p_high):
        raise ValueError("probabilities contain NaN")
    if p_low < 0.0 or p_high > 1.0:
        raise ValueError(f"probabilities span [{p_low}, {p_high}], outside [0, 1]")


def check_bnstats(
    stats: BnStats | BnAggregate,
    *,
    fingerprint: str | None,
    channels: int | None,
) -> None:
    """Channel count within limits and equal to the local model's, layout fingerprint equal to
    the local one (when given), finite means, finite non-negative variances."""
    if stats.channels > MAX_BN_CHANNELS:
        raise ValueError(f"{stats.channels} BN channels exceed the limit {MAX_BN_CHANNELS}")
    if fingerprint is not None and stats.layout_fingerprint != fingerprint:
        raise ValueError(
            f"BN layout fingerprint {stats.layout_fingerprint!r} does not match the local model's {fingerprint!r}"
        )
    if channels is not None and stats.channels != channels:
        raise ValueError(f"{stats.channels} BN channels, the local model has {channels}")
    if not np.isfinite(stats.means).all():
        raise ValueError("BN means contain NaN or infinity")
    if not np.isfinite(stats.variances).all():
        raise ValueError("BN variances contain NaN or infinity")
    if float(stats.variances.min()) < 0.0:
        raise ValueError("BN variances contain negative values")
