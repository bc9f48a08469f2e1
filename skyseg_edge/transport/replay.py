"""`ReplaySession`: the Zenoh side of `skyseg-edge replay` (`recording/replay.py`).

It puts recorded payloads on their keys byte for byte, as the nodes that sent them: it holds
the liveliness token of each node it stands in for (so a leader waits for and gives cells to
replayed followers), declares each key's publisher with the congestion control the Transport
uses for its kind, and can watch the patch requests and the liveliness of the live nodes (to
answer a live leader's requests with recorded results). It counts nothing and checks nothing:
what it puts is what a node once received.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

import zenoh

from skyseg_edge.transport import keys
from skyseg_edge.transport.config import ZenohSettings
from skyseg_edge.transport.session import _LARGE_KINDS, _declare_publisher, _open_session

log = logging.getLogger(__name__)


class ReplaySession:
    """One replayer's session on `swarm`; close it (or use it as a context manager)."""

    def __init__(self, settings: ZenohSettings, *, swarm: str):
        self.swarm = keys.validate_swarm(swarm)
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list = []
        self._session = _open_session(settings)

    def stand_in_for(self, role: str, node_id: int) -> None:
        """Hold node `role`/`node_id`'s liveliness token, as that node would."""
        self._declared.append(self._session.liveliness().declare_token(keys.alive_key(self.swarm, role, node_id)))

    def on_patch_requests(self, callback: Callable[[str, bytes], None]) -> None:
        """`callback(key, payload)` for every patch request of the swarm (on a Zenoh thread)."""
        self._declared.append(self._session.declare_subscriber(
            keys.all_patch_requests(self.swarm), lambda sample: callback(str(sample.key_expr), sample.payload.to_bytes())))

    def on_liveliness(self, callback: Callable[[str, int, bool], None]) -> None:
        """`callback(role, node_id, joined)` for every node alive now and every change."""
        def changed(sample: zenoh.Sample) -> None:
            try:
                parsed = keys.parse_key(str(sample.key_expr))
            except ValueError:
                return
            callback(parsed.role, parsed.ids[0], sample.kind == zenoh.SampleKind.PUT)

        self._declared.append(self._session.liveliness().declare_subscriber(
            keys.all_alive(self.swarm), changed, history=True))

    def prepare(self, key: str) -> None:
        """Declare `key`'s publisher now (a router learns where its subscribers are)."""
        self._publisher(key)

    def wait_for_subscriber(self, key: str, timeout_s: float) -> bool:
        """Wait until some subscriber matches `key`; False on timeout."""
        publisher = self._publisher(key)
        deadline = time.monotonic() + timeout_s
        while not publisher.matching_status.matching:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def put(self, key: str, payload: bytes) -> None:
        """Put `payload` on `key` as it is."""
        self._publisher(key).put(payload)

    def _publisher(self, key: str) -> zenoh.Publisher:
        with self._lock:
            publisher = self._publishers.get(key)
            if publisher is None:
                publisher = _declare_publisher(self._session, key, large=keys.parse_key(key).kind in _LARGE_KINDS)
                self._publishers[key] = publisher
            return publisher

    def close(self) -> None:
        self._session.close()

    def __enter__(self) -> ReplaySession:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
