"""An outsider on a secure swarm's endpoint (run as a subprocess until SIGTERM): it subscribes to
every key and puts garbage on the swarm's keys, then prints how many samples it received.

usage: python tls_outsider.py SWARM ENDPOINT [IDENTITY_DIR NODE]
  without an identity it connects over plain TCP; with one (another CA's), over TLS
"""

from __future__ import annotations

import signal
import sys
import threading

import zenoh

from skyseg_edge.certs import identity_files
from skyseg_edge.transport import ZenohSettings, keys, loopback_endpoint


def main() -> None:
    swarm, endpoint = sys.argv[1], sys.argv[2]
    identity = identity_files(sys.argv[3], sys.argv[4]) if len(sys.argv) > 4 else None
    protocol = "tls" if identity else "tcp"
    settings = ZenohSettings(connect=(endpoint.replace("tls/", f"{protocol}/", 1),),
                             listen=(loopback_endpoint(0, protocol),), tls=identity)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = zenoh.open(settings.to_zenoh_config())
    garbage = b"\x81\xa1x\x01" * 16
    received = []  # the swarm's samples: not the ones this session puts itself
    subscriber = session.declare_subscriber(
        f"{swarm}/**", lambda sample: received.append(1) if sample.payload.to_bytes() != garbage else None)
    token = session.liveliness().declare_token(keys.alive_key(swarm, keys.FOLLOWER, 1))
    targets = [keys.patch_key(swarm, 1), keys.patch_key(swarm, 2), keys.result_key(swarm, 1),
               keys.bnstats_key(swarm, 1, 2), keys.bnstats_key(swarm, 2, 1)]
    print("ready", flush=True)
    while not stop.wait(0.1):
        for key in targets:
            session.put(key, garbage)
    token.undeclare()
    subscriber.undeclare()
    session.close()
    print(f"received {len(received)}", flush=True)


if __name__ == "__main__":
    main()
