"""Puts malformed payloads on every data key of a swarm until killed (run as a subprocess).

usage: python garbage_injector.py SWARM ENDPOINT FOLLOWERS
"""

from __future__ import annotations

import sys
import time

import numpy as np

from skyseg_edge.protocol import BnStats, RefinementResult, encode
import zenoh

from skyseg_edge.transport import ZenohSettings, loopback_endpoint
from skyseg_edge.transport import keys


def garbage_payloads(rng: np.random.Generator) -> list[bytes]:
    labels = np.full((40, 60), 99, np.int16)  # out of range for any model here
    probabilities = np.full((40, 60), 0.5, np.float32)
    bad_result = encode(RefinementResult(frame_id=0, follower_id=1, patch=(0, 0), labels=labels,
                                         probabilities=probabilities), swarm="skyseg", sender="follower-1")
    foreign = encode(BnStats(frame_id=0, sender_id=2, layout_fingerprint="not-our-model",
                             means=np.zeros(8, np.float16), variances=np.ones(8, np.float16)),
                     swarm="skyseg", sender="follower-2")
    return [rng.bytes(64), rng.bytes(5000), b"", bad_result, bad_result[:-100], foreign, b"\x81\xa1x\x01"]


def main() -> None:
    swarm, endpoint, followers = sys.argv[1], sys.argv[2], int(sys.argv[3])
    session = zenoh.open(ZenohSettings(connect=(endpoint,), listen=(loopback_endpoint(0),)).to_zenoh_config())
    rng = np.random.default_rng(0)
    targets = []
    for follower in range(1, followers + 1):
        targets += [keys.patch_key(swarm, follower), keys.result_key(swarm, follower)]
        targets += [keys.bnstats_key(swarm, follower, peer) for peer in range(1, followers + 1) if peer != follower]
    try:
        while True:
            for key in targets:
                for payload in garbage_payloads(rng):
                    session.put(key, payload)
            print("injected", flush=True)
            time.sleep(0.3)
    finally:
        session.close()


if __name__ == "__main__":
    main()
