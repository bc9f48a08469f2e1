"""A compromised member of a secure swarm (run as a subprocess until SIGTERM): it holds a valid
certificate (follower 2's), but its own session enforces nothing, and it tries what that
certificate's row of the access table does not grant: it puts garbage on other followers'
result and BN-stat keys and on patch requests, declares other nodes' liveliness tokens, and
subscribes to keys that are not its own. Then it prints what it received:

    received N        samples of the swarm on keys it may not read (its own puts excluded)
    tokens A,B,...    the liveliness tokens it saw (what its row lets it watch: proof it is in)

usage: python acl_intruder.py SWARM ENDPOINT IDENTITY_DIR NODE
"""

from __future__ import annotations

import signal
import sys
import threading

import zenoh

from skyseg_edge.certs import identity_files
from skyseg_edge.transport import ZenohSettings, keys, loopback_endpoint


def main() -> None:
    swarm, endpoint, identity_dir, node = sys.argv[1:5]
    settings = ZenohSettings(connect=(endpoint,), listen=(loopback_endpoint(0, "tls"),),
                             tls=identity_files(identity_dir, node))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = zenoh.open(settings.to_zenoh_config())
    garbage = b"\x81\xa1x\x01" * 16
    received = []
    tokens_seen = set()

    def on_sample(sample: zenoh.Sample) -> None:
        if sample.payload.to_bytes() != garbage:
            received.append(str(sample.key_expr))

    subscribers = [session.declare_subscriber(key, on_sample) for key in (
        keys.patch_key(swarm, 1), keys.patch_key(swarm, 3), keys.all_results(swarm), keys.bnstats_to(swarm, 3),
        f"{swarm}/**")]
    watcher = session.liveliness().declare_subscriber(
        keys.all_alive(swarm), lambda sample: tokens_seen.add(str(sample.key_expr)), history=True)
    forged_tokens = [session.liveliness().declare_token(key) for key in (
        keys.alive_key(swarm, keys.LEADER, 0), keys.alive_key(swarm, keys.FOLLOWER, 3),
        keys.alive_key(swarm, keys.FOLLOWER, 4))]
    targets = [keys.result_key(swarm, 3), keys.result_key(swarm, 1), keys.patch_key(swarm, 1),
               keys.patch_key(swarm, 3), keys.bnstats_key(swarm, 3, 1), keys.bnstats_key(swarm, 1, 3)]
    publishers = [session.declare_publisher(key) for key in targets]
    print("ready", flush=True)
    while not stop.wait(0.1):
        for publisher in publishers:
            publisher.put(garbage)
    for entity in (*publishers, *forged_tokens, watcher, *subscribers):
        entity.undeclare()
    session.close()
    print(f"received {len(received)} {sorted(set(received))}", flush=True)
    print(f"tokens {','.join(sorted(tokens_seen))}", flush=True)


if __name__ == "__main__":
    main()
