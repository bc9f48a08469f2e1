"""The only place that opens Zenoh sessions: config, keys, liveliness, byte counters.

One file per concern: `config` (ZenohSettings, environment, loopback ports), `keys` (key
expressions), `counters` (ByteCounters), `inbox` (queue items), `liveliness` (alive nodes),
`session` (Transport), `shutdown` (SIGINT/SIGTERM). docs/wire-format.md describes the whole.
"""

from skyseg_edge.transport.config import (
    ZenohSettings,
    free_loopback_ports,
    loopback_endpoint,
)
from skyseg_edge.transport.counters import ByteCounters
from skyseg_edge.transport.inbox import LivelinessEvent, Received
from skyseg_edge.transport.keys import FOLLOWER, LEADER, LEADER_ID
from skyseg_edge.transport.session import Transport, declare_publisher, open_session
from skyseg_edge.transport.shutdown import stop_on_signals

__all__ = [
    "FOLLOWER",
    "LEADER",
    "LEADER_ID",
    "ByteCounters",
    "LivelinessEvent",
    "Received",
    "Transport",
    "ZenohSettings",
    "free_loopback_ports",
    "declare_publisher",
    "loopback_endpoint",
    "open_session",
    "stop_on_signals",
]
