"""One node's side of the emulated radio links, on its device clock.

Every process models every link it takes part in with the same `LinkModel` profile and seed, so
both ends of a link draw the same jitter and retransmissions. A message travels like this:

- the sender schedules it on its own radio (`send`): that keeps its transmitter busy (one
  half-duplex radio per node on a shared channel) and gives the time transmission starts, which
  the sender stamps on the message as its device-clock send time;
- with a `drop` in the profile, the sender may draw that the message is lost whole
  (`transmit`): it still keeps the sender's radio busy for its airtime, but is not sent;
- the receiver schedules the same message from that stamp on its side (`receive`), which adds
  its own radio's queueing (three results into one leader arrive one after another), and moves
  its device clock to the delivery time when it uses the message.

Every message it schedules, sent, dropped or received, is logged on the air (`airtime`): on its
link and, as the profile shares the channel, on this node's radio or the swarm's channel, for
the busy fraction of each over a window of device time (`emulation/airtime.py`).
"""

from __future__ import annotations

from skyseg_edge.emulation.airtime import RADIO_CHANNEL, SWARM_CHANNEL, AirtimeLog
from skyseg_edge.emulation.link import LinkModel, LinkProfile, Sharing, Transfer, link_name


class Radio:
    """The links of node `node` (e.g. `leader`, `follower-2`) under one link profile."""

    def __init__(self, node: str, profile: LinkProfile, seed: int = 0):
        self.node = node
        self.links = LinkModel(profile, seed=seed)
        #: This node's transmissions on the air, per channel.
        self.airtime = AirtimeLog()
        shared = {Sharing.RADIO: [RADIO_CHANNEL.format(node=node)], Sharing.SWARM: [SWARM_CHANNEL],
                  Sharing.LINK: []}
        self._shared_channels = shared[profile.sharing]

    def _on_air(self, transfer: Transfer) -> Transfer:
        self.airtime.record([link_name(transfer.src, transfer.dst), *self._shared_channels],
                            transfer.start_ms, transfer.end_ms)
        return transfer

    def send(self, receiver: str, payload_bytes: int, now_ms: float) -> float:
        """Schedule an outgoing message at device time `now_ms`; the device time to stamp on it
        (when its transmission starts)."""
        return self._on_air(self.links.schedule(self.node, receiver, payload_bytes, now_ms)).start_ms

    def transmit(self, receiver: str, payload_bytes: int, now_ms: float) -> Transfer:
        """Schedule an outgoing message at device time `now_ms`, drawing whether the link drops
        it whole; its `start_ms` is the device time to stamp on it, and a `dropped` one must not
        be put on the network."""
        dropped = self.links.drops(self.node, receiver)
        return self._on_air(self.links.schedule(self.node, receiver, payload_bytes, now_ms, dropped=dropped))

    def receive(self, sender: str, payload_bytes: int, sent_device_ms: float) -> Transfer:
        """Schedule an incoming message stamped `sent_device_ms`; its `delivery_ms` is when it is
        in this node's hands."""
        return self._on_air(self.links.schedule(sender, self.node, payload_bytes, sent_device_ms))

    def busy(self, start_ms: float, end_ms: float) -> dict:
        """This node's channels over the device-time window [start_ms, end_ms]: the link
        profile's name, the window's length (`window_device_ms`) and per channel `busy_ms` and
        `busy_fraction` (`AirtimeLog.window`)."""
        return {"link_profile": self.links.profile.name, "window_device_ms": end_ms - start_ms,
                "channels": self.airtime.window(start_ms, end_ms)}
