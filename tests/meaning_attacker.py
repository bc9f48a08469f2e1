"""An outsider on a swarm's Zenoh domain that sends well-formed messages wrong in meaning (run as a
subprocess until killed). Each ATTACK is one of the faults a node once failed on:

    requests  patch requests to follower 2: a scene beyond the data set, a zero-size box (its
              GPS corners all one point), and once a frame far ahead (valid in every field)
    results   results in follower 1's name for frames 0..9 whose timings lack every stage
    tokens    liveliness tokens of followers that do not exist (0 and 1000)
    flood     oversized payloads on the result keys, junk BN statistics from non-members, and
              garbage patch requests, as fast as it can
    bnstats   BN statistics in follower 3's name to followers 1 and 2 for frames 0..BN_FRAMES - 1,
              valid in every field (the follower model's layout) but extreme: every mean and
              variance the largest finite fp16 value, as a faulty follower 3 would share them

usage: python meaning_attacker.py SWARM ENDPOINT ATTACK[,ATTACK...]
"""

from __future__ import annotations

import sys
import time

import numpy as np
import zenoh

from skyseg_edge.config import MissionConfig
from skyseg_edge.protocol import BnStats, PatchRequest, RefinementResult, encode
from skyseg_edge.transport import ZenohSettings, keys, loopback_endpoint
from skyseg_edge.world import mission_world

FAR_FRAME = 40
#: Frames the extreme BN statistics are sent for: more than the fault tests fly.
BN_FRAMES = 8


def request(world, *, frame_id: int, scene_index: int, box_gps=None) -> PatchRequest:
    cell = world.cells(min(scene_index, len(world) - 1))[0]
    geo = world.scene(min(scene_index, len(world) - 1)).geo
    return PatchRequest(frame_id=frame_id, follower_id=2, scene_index=scene_index, patch=(0, 0),
                        grid=world.setup.grid, box=(cell.x0, cell.y0, cell.x1, cell.y1),
                        box_gps=box_gps or cell.to_gps(geo), capture_hw=world.setup.follower_hw,
                        deadline_device_ms=1e9, participants=(2,))


def bad_requests(world) -> list[PatchRequest]:
    point = world.cells(1)[0].to_gps(world.scene(1).geo)[0]
    return [request(world, frame_id=1, scene_index=len(world) + 5),
            request(world, frame_id=1, scene_index=1, box_gps=(point,) * 4)]


def main() -> None:
    swarm, endpoint, attacks = sys.argv[1], sys.argv[2], set(sys.argv[3].split(","))
    session = zenoh.open(ZenohSettings(connect=(endpoint,), listen=(loopback_endpoint(0),)).to_zenoh_config())
    world = mission_world(MissionConfig())
    h, w = world.setup.follower_hw
    tokens = []
    if "tokens" in attacks:
        tokens = [session.liveliness().declare_token(keys.alive_key(swarm, keys.FOLLOWER, i)) for i in (0, 1000)]
    rng = np.random.default_rng(0)
    far_sent = False
    extreme = None
    if "bnstats" in attacks:
        from skyseg_edge.models import bn_layout, create

        layout = bn_layout(create("deeplabv3plus-mobilenetv2", len(world.class_names)))
        largest = np.full(layout.total_channels, np.finfo(np.float16).max, np.float16)
        extreme = [encode(BnStats(frame_id=frame_id, sender_id=3, layout_fingerprint=layout.fingerprint,
                                  means=largest, variances=largest), swarm=swarm, sender="follower-3")
                   for frame_id in range(BN_FRAMES)]
    try:
        while True:
            if "requests" in attacks:
                for message in bad_requests(world):
                    session.put(keys.patch_key(swarm, 2), encode(message, swarm=swarm, sender="leader"))
                if not far_sent:
                    far = request(world, frame_id=FAR_FRAME, scene_index=FAR_FRAME)
                    session.put(keys.patch_key(swarm, 2), encode(far, swarm=swarm, sender="leader"))
                    far_sent = True
            if "results" in attacks:
                for frame_id in range(10):
                    result = RefinementResult(frame_id=frame_id, follower_id=1, patch=(0, 0),
                                              labels=np.zeros((h, w), np.int16),
                                              probabilities=np.full((h, w), 0.5, np.float32), timings_ms={})
                    session.put(keys.result_key(swarm, 1), encode(result, swarm=swarm, sender="follower-1"))
            if "flood" in attacks:
                oversized = rng.bytes(8 * 1024 * 1024)
                for follower in (1, 2):
                    session.put(keys.result_key(swarm, follower), oversized)
                    session.put(keys.patch_key(swarm, follower), rng.bytes(256))
                    junk = BnStats(frame_id=0, sender_id=7, layout_fingerprint="x", means=np.zeros(8, np.float16),
                                   variances=np.ones(8, np.float16))
                    for _ in range(50):
                        session.put(keys.bnstats_key(swarm, follower, 7), encode(junk, swarm=swarm, sender="follower-7"))
            if extreme is not None:
                for payload in extreme:
                    for follower in (1, 2):
                        session.put(keys.bnstats_key(swarm, follower, 3), payload)
            print("sent", flush=True)
            time.sleep(0.2)
    finally:
        for token in tokens:
            token.undeclare()
        session.close()


if __name__ == "__main__":
    main()
