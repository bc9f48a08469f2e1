"""A frame's device-clock latency: its critical path through the leader and the followers.

One frame (DESIGN section 1): the leader infers and selects patches, sends one PatchRequest per
follower; each follower receives it, captures its patch, infers and sends its RefinementResult
(then its BN stats to every peer); the leader fuses once the last result is in. Hence

    latency = leader_inference + selection
              + max over followers (request_transit + capture + follower_inference + result_transit)
              + fusion

where each transit is delivery minus send on the device clock, queueing included.
`critical_path_ms` computes it from stage times (the nodes' records); `predict_frame` produces
those stage times from a device profile and a link model alone.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from skyseg_edge.emulation.device import SDD_INPUT_HW, DeviceProfile
from skyseg_edge.emulation.link import LinkModel, Transfer
from skyseg_edge.protocol import PAPER_BNSTATS_BYTES, PAPER_RESULT_BYTES



@dataclass(frozen=True)
class FollowerPath:
    """One follower's part of a frame on the device clock, in ms."""

    request_transit_ms: float
    capture_ms: float
    inference_ms: float
    result_transit_ms: float

    @property
    def total_ms(self) -> float:
        return self.request_transit_ms + self.capture_ms + self.inference_ms + self.result_transit_ms


def critical_path_ms(
    leader_inference_ms: float,
    selection_ms: float,
    followers: Iterable[FollowerPath],
    fusion_ms: float,
) -> float:
    """A frame's latency: the leader's stages plus its slowest follower (module docstring)."""
    slowest_follower_ms = max((path.total_ms for path in followers), default=0.0)
    return leader_inference_ms + selection_ms + slowest_follower_ms + fusion_ms


@dataclass(frozen=True)
class FramePrediction:
    """The modelled stage times of one frame and every message it sent."""

    leader_inference_ms: float
    selection_ms: float
    followers: dict[str, FollowerPath]
    fusion_ms: float
    transfers: tuple[Transfer, ...]

    @property
    def latency_ms(self) -> float:
        return critical_path_ms(self.leader_inference_ms, self.selection_ms, self.followers.values(), self.fusion_ms)


def predict_frame(
    device: DeviceProfile,
    links: LinkModel,
    followers: Sequence[str],
    *,
    request_bytes: int,
    result_bytes: int = PAPER_RESULT_BYTES,
    bnstats_bytes_per_peer: int = PAPER_BNSTATS_BYTES,
    leader: str = "leader",
    leader_model: str = "segformer-b1",
    leader_hw: tuple[int, int] = SDD_INPUT_HW,
    follower_model: str = "deeplabv3plus-mobilenetv2",
    follower_hw: tuple[int, int] = SDD_INPUT_HW,
    selection_ms: float = 0.0,
    capture_ms: float = 0.0,
    fusion_ms: float = 0.0,
    start_ms: float = 0.0,
) -> FramePrediction:
    """Model one frame that starts at device time `start_ms` with idle followers and radios.

    Selection, capture and fusion have no device model: their device times are given. Each
    follower sends its result first and then its BN stats to every other follower (none with
    `bnstats_bytes_per_peer=0`); the sends of all followers go to the link model in time order
    (result before BN stats at equal times).
    """
    if device.is_wall_clock:
        raise ValueError(f"device profile {device.name!r} has no latency model to predict from")
    leader_inference_ms = device.inference_ms(leader_model, leader_hw, wall_ms=0.0)
    follower_inference_ms = device.inference_ms(follower_model, follower_hw, wall_ms=0.0)
    requests_sent_ms = start_ms + leader_inference_ms + selection_ms
    requests = {name: links.schedule(leader, name, request_bytes, requests_sent_ms) for name in followers}

    sends: list[tuple[float, int, int, str, str, int]] = []
    for index, name in enumerate(followers):
        sent_ms = requests[name].delivery_ms + capture_ms + follower_inference_ms
        sends.append((sent_ms, index, 0, name, leader, result_bytes))
        if bnstats_bytes_per_peer:
            sends.extend((sent_ms, index, 1, name, peer, bnstats_bytes_per_peer) for peer in followers if peer != name)
    transfers = [links.schedule(src, dst, nbytes, sent_ms) for sent_ms, _, _, src, dst, nbytes in sorted(sends)]
    results = {transfer.src: transfer for transfer in transfers if transfer.dst == leader}

    paths = {
        name: FollowerPath(
            request_transit_ms=requests[name].transit_ms,
            capture_ms=capture_ms,
            inference_ms=follower_inference_ms,
            result_transit_ms=results[name].transit_ms,
        )
        for name in followers
    }
    return FramePrediction(
        leader_inference_ms=leader_inference_ms,
        selection_ms=selection_ms,
        followers=paths,
        fusion_ms=fusion_ms,
        transfers=(*requests.values(), *transfers),
    )
