"""A Zenoh router: one session in router mode, held open until it is told to stop.

It stands in for zenohd where the swarm needs a router and no container runs one
(`skyseg-edge router`, which the namespace runner starts for an `eclipse/zenoh` service). It is
the same Zenoh release as zenohd, without zenohd's plugins and admin space, which the swarm does
not use; multicast scouting and shared memory are off as in every session of the project.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable

from skyseg_edge.transport.config import ZenohSettings
from skyseg_edge.transport.session import _open_session

#: How often the router looks at its stop event.
_POLL_S = 0.5


def serve_router(settings: ZenohSettings, stop: threading.Event,
                 on_ready: Callable[[str], None] = lambda endpoints: None) -> None:
    """Open a session with `settings` in router mode, call `on_ready` with its listen endpoints
    (a JSON list), hold the session until `stop` is set, then close it. Raises ValueError (a bad
    config file) or ConnectionError (Zenoh refuses the session) before anything is open."""
    settings = dataclasses.replace(settings, mode="router")
    endpoints = settings.to_zenoh_config().get_json("listen/endpoints")
    session = _open_session(settings)
    try:
        on_ready(endpoints)
        while not stop.wait(_POLL_S):
            pass
    finally:
        session.close()
