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
"""

from __future__ import annotations

from skyseg_edge.emulation.link import LinkModel, LinkProfile, Transfer


class Radio:
    """The links of node `node` (e.g. `leader`, `follower-2`) under one link profile."""

    def __init__(self, node: str, profile: LinkProfile, seed: int = 0):
        self.node = node
        self.links = LinkModel(profile, seed=seed)

    def send(self, receiver: str, payload_bytes: int, now_ms: float) -> float:
        """Schedule an outgoing message at device time `now_ms`; the device time to stamp on it
        (when its transmission starts)."""
        return self.links.schedule(self.node, receiver, payload_bytes, now_ms).start_ms

    def transmit(self, receiver: str, payload_bytes: int, now_ms: float) -> Transfer:
        """Schedule an outgoing message at device time `now_ms`, drawing whether the link drops
        it whole; its `start_ms` is the device time to stamp on it, and a `dropped` one must not
        be put on the network."""
        dropped = self.links.drops(self.node, receiver)
        return self.links.schedule(self.node, receiver, payload_bytes, now_ms, dropped=dropped)

    def receive(self, sender: str, payload_bytes: int, sent_device_ms: float) -> Transfer:
        """Schedule an incoming message stamped `sent_device_ms`; its `delivery_ms` is when it is
        in this node's hands."""
        return self.links.schedule(sender, self.node, payload_bytes, sent_device_ms)
