"""Each method's latency on the emulated onboard computer (the paper's TX2 column).

Per frame and as the paper counts it (communication not counted): a single UAV runs its model on
the whole scene at the fused size; the leader alone runs SegFormer on its capture; SkySeg's
critical path is the leader's inference followed by one follower's inference (the followers run
in parallel), `emulation.critical_path_ms` with zero transit, capture, selection and fusion.
"""

from __future__ import annotations

from typing import Mapping

from skyseg_edge.data import CameraSetup
from skyseg_edge.emulation import DEFAULT_DEVICE, FollowerPath, critical_path_ms, get_device_profile
from skyseg_edge.evaluation.matrix import LEADER_ROLE, Run, SingleUavRun
from skyseg_edge.evaluation.runs import InferenceLog


def method_latency_ms(run: Run, *, model_names: Mapping[str, str], setup: CameraSetup, log: InferenceLog,
                      device: str = DEFAULT_DEVICE) -> float:
    """Device latency of one frame of `run`, ms.

    model_names: the model of each checkpoint role; log: the measured wall times, which only a
    wall-clock profile (`host`) uses.
    """
    profile = get_device_profile(device)

    def inference_ms(role: str, input_hw: tuple[int, int]) -> float:
        name = model_names[role]
        wall_ms = log.mean_ms(name, input_hw)
        return profile.inference_ms(name, input_hw, float("nan") if wall_ms is None else wall_ms)

    if isinstance(run, SingleUavRun):
        return inference_ms(run.role, setup.fused_hw)
    leader_ms = inference_ms(LEADER_ROLE, setup.leader_hw)
    if run.followers == 0:
        return leader_ms
    follower = FollowerPath(request_transit_ms=0.0, capture_ms=0.0,
                            inference_ms=inference_ms(run.follower_role, setup.follower_hw), result_transit_ms=0.0)
    return critical_path_ms(leader_ms, 0.0, [follower], 0.0)
