"""The only place that knows Zenoh: sessions, config, endpoints, keys, liveliness, byte counters.

One file per concern: `config` (ZenohSettings, environment, loopback ports), `keys` (key
expressions), `counters` (ByteCounters), `inbox` (queue items and the per-kind, per-sender `Inbox`), `liveliness` (alive nodes), `membership` (who holds an id: the leader's
members answer, each holder's own),
`session` (Transport; its parts `claim`: who else holds this node's id, `reports`: the
end-of-mission report queries), `options` (the nodes' Zenoh options and the roles' default topology),
`router` (a router session), `shutdown` (SIGINT/SIGTERM), `access` (the access table, role ->
keys, and the Zenoh `access_control` of a secure swarm). docs/wire-format.md describes the whole.
"""

from skyseg_edge.transport.claim import NodeIdTaken
from skyseg_edge.transport.config import (
    ZenohSettings,
    free_loopback_ports,
    loopback_endpoint,
)
from skyseg_edge.transport.counters import ByteCounters
from skyseg_edge.transport.inbox import Delivery, Inbox, LivelinessEvent, Received
from skyseg_edge.transport.keys import FOLLOWER, LEADER, LEADER_ID
from skyseg_edge.transport.session import Transport
from skyseg_edge.transport.shutdown import stop_on_signals

__all__ = [
    "FOLLOWER",
    "LEADER",
    "LEADER_ID",
    "ByteCounters",
    "Delivery",
    "Inbox",
    "LivelinessEvent",
    "NodeIdTaken",
    "Received",
    "Transport",
    "ZenohSettings",
    "free_loopback_ports",
    "loopback_endpoint",
    "stop_on_signals",
]
