"""The BN gate: which peers' statistics a follower lets into its adaptation at all.

Admission (nodes/admission.py) checks that a BN-stat message is well formed and comes from a
member; it cannot tell honest statistics from a member's wrong ones. The gate screens what is
left, per peer, before the statistics enter the memory bank, and refuses two kinds:

- `replayed`: statistics some peer already shared for another frame, or another peer shared,
  bit for bit (a stale replay of a recorded message, or a copy). Honest statistics are measured
  on a new capture every frame, so they never repeat; the same statistics again from the same
  peer for the *same* frame are a duplicate delivery, not a replay, and pass. The gate remembers
  the digests of the last `REPLAY_MEMORY` payloads it let through.
- `implausible`: statistics farther from the model's source statistics than any camera sees.
  Per BN layer l, with the source statistics (mu_s, var_s) of its C_l channels:

      z_c = (mu_c - mu_s,c) / sqrt(var_s,c + eps)        r_c = ln((var_c + eps) / (var_s,c + eps))
      distance_l = sqrt(mean_c(z_c^2 + r_c^2))

  and the payload's distance is the largest distance_l over the layers. A payload beyond
  `PLAUSIBLE_DISTANCE` is refused. The bound is four times the largest distance of honest
  statistics measured on the validation split under every weather and severity
  (`python -m bench bn_gate`, docs/algorithms.md), so honest statistics pass and the
  adaptation of an honest swarm is what it is without the gate, bit for bit.

What the gate does not stop: wrong statistics within the honest range (sign flips of small
means, a replay with noise added). The coordinate-wise median (`--bn-aggregation median`)
bounds those with three or more followers; docs/security.md says what remains.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from skyseg_edge.adapt.bn import CrossDeviceBnAdaptation

#: Reasons the gate refuses a peer's statistics (counted under `rejected.bnstats`).
REPLAYED = "replayed"
IMPLAUSIBLE = "implausible"

#: Payloads whose digests the gate remembers (64 frames of three peers, and more).
REPLAY_MEMORY = 256

#: Largest distance (see the module docstring) of statistics the gate lets through: 4 x 5.001
#: (20.003), the largest honest distance on the validation split (frost at severity 5; clean at
#: most 2.23), rounded up.
PLAUSIBLE_DISTANCE = 20.1

#: eps of the distance: the BN layers' own (torch's default).
_EPS = 1e-5


def layer_distances(means: np.ndarray, variances: np.ndarray, source_means: np.ndarray,
                    source_variances: np.ndarray, channels: tuple[int, ...]) -> np.ndarray:
    """distance_l (layers,) of statistics means / variances (C,) from the source ones (C,),
    C = sum(channels), layers in layout order."""
    mean = means.astype(np.float64)
    var = np.maximum(variances.astype(np.float64), 0.0)
    source_var = source_variances.astype(np.float64)
    z = (mean - source_means.astype(np.float64)) / np.sqrt(source_var + _EPS)
    r = np.log((var + _EPS) / (source_var + _EPS))
    squares = z * z + r * r
    starts = np.concatenate([[0], np.cumsum(channels)[:-1]]).astype(np.intp)
    return np.sqrt(np.add.reduceat(squares, starts) / np.asarray(channels, dtype=np.float64))


def statistics_distance(means: np.ndarray, variances: np.ndarray, source_means: np.ndarray,
                        source_variances: np.ndarray, channels: tuple[int, ...]) -> float:
    """The payload's distance: the largest of its layers' distances."""
    return float(layer_distances(means, variances, source_means, source_variances, channels).max())


def payload_digest(means: np.ndarray, variances: np.ndarray) -> bytes:
    """16-byte digest of a payload's fp16 means and variances."""
    return hashlib.blake2b(means.tobytes() + variances.tobytes(), digest_size=16).digest()


class BnGate:
    """One follower's gate on its peers' BN statistics (not thread-safe: one receiving thread).

    source_means, source_variances: fp32 (C,) the follower's source statistics in layout order;
    channels: the layout's channels per layer.
    """

    def __init__(self, source_means: np.ndarray, source_variances: np.ndarray, channels: tuple[int, ...],
                 bound: float | None = None):
        self.source_means = np.asarray(source_means, dtype=np.float32)
        self.source_variances = np.asarray(source_variances, dtype=np.float32)
        self.channels = tuple(int(c) for c in channels)
        self.bound = PLAUSIBLE_DISTANCE if bound is None else bound
        #: digest -> (peer id, frame id) of the payloads let through, oldest first.
        self._seen: OrderedDict[bytes, tuple[int, int]] = OrderedDict()

    @classmethod
    def of_adaptation(cls, adaptation: CrossDeviceBnAdaptation) -> BnGate:
        """The gate of a follower whose BN adaptation is `adaptation`: its source statistics and layout."""
        return cls(*adaptation.source_statistics(), adaptation.layout.channels)

    def screen(self, peer_id: int, frame_id: int, means: np.ndarray, variances: np.ndarray) -> str | None:
        """None if peer `peer_id`'s statistics of `frame_id` may enter the bank, else the reason
        (`REPLAYED`, `IMPLAUSIBLE`). A payload let through is remembered for the replay check."""
        digest = payload_digest(means, variances)
        origin = (peer_id, frame_id)
        if self._seen.get(digest, origin) != origin:
            self._seen.move_to_end(digest)  # a replay kept up stays remembered
            return REPLAYED
        if not self.distance(means, variances) <= self.bound:
            return IMPLAUSIBLE
        self._seen[digest] = origin
        self._seen.move_to_end(digest)
        while len(self._seen) > REPLAY_MEMORY:
            self._seen.popitem(last=False)
        return None

    def distance(self, means: np.ndarray, variances: np.ndarray) -> float:
        """The distance of statistics (C,) from this follower's source statistics (module docstring)."""
        return statistics_distance(means, variances, self.source_means, self.source_variances, self.channels)

    def clear(self) -> None:
        """Forget every peer's payloads (a new mission starts)."""
        self._seen.clear()
