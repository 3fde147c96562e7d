"""Keep a channel open to every teammate in radio range, whatever happens to the links.

A phone app wants "one open channel per teammate", but the radio reports pages that time out (the teammate is not
yet in range), links dropped by the supervision timeout and peers that leave and come back. `MeshLinks` turns those
events into retries, so the app only asks which channels are open. To avoid two channels per pair, the device with
the lower address connects and the other accepts.
"""

from __future__ import annotations

import logging

from . import constants as c
from .channel import Channel, Connected, ConnectFailed, Disconnected, Event, PeerFound, PeerLost
from .device import BluetoothDevice

log = logging.getLogger(__name__)

DEFAULT_RETRY_US = 2_000_000


class MeshLinks:
    """Wraps a device: `poll()` passes every event through after doing the bookkeeping."""

    def __init__(self, device: BluetoothDevice, psm: int = 0x1001, mtu: int = c.DEFAULT_MTU,
                 retry_us: int = DEFAULT_RETRY_US) -> None:
        if retry_us <= 0:
            raise ValueError(f"retry_us must be positive, got {retry_us}")
        self.device = device
        self.psm = psm
        self.mtu = mtu
        self.retry_us = retry_us
        self._channels: dict[str, Channel] = {}  # peer -> newest channel (any state but closed)
        self._retry_pending: set[str] = set()
        self.retries = 0
        self.links_lost = 0  # open channels that went down (supervision timeout, peer gone)
        device.listen(psm, mtu=mtu)

    @property
    def open_channels(self) -> dict[str, Channel]:
        return {peer: ch for peer, ch in self._channels.items() if ch.is_open}

    def broadcast(self, data: bytes) -> int:
        """Send one SDU on every open channel; returns how many. Raises L2capError(KErrTooBig) over an MTU."""
        channels = list(self.open_channels.values())
        for ch in channels:
            ch.send(data)
        return len(channels)

    def poll(self) -> list[Event]:
        events = self.device.poll()
        if not events:
            return events
        for ev in events:
            if isinstance(ev, PeerFound):
                self._maybe_connect(ev.addr)
            elif isinstance(ev, Connected):
                old = self._channels.get(ev.channel.peer)
                if old is not None and old is not ev.channel and old.is_open:
                    ev.channel.close()  # one channel per pair is enough
                else:
                    self._channels[ev.channel.peer] = ev.channel
            elif isinstance(ev, ConnectFailed | Disconnected):
                peer = ev.channel.peer
                self.links_lost += isinstance(ev, Disconnected)
                if self._channels.get(peer) is ev.channel:
                    del self._channels[peer]
                    self._schedule_retry(peer)
            elif isinstance(ev, PeerLost):
                self._channels.pop(ev.addr, None)
        return events

    def _connects_to(self, peer: str) -> bool:
        return self.device.addr < peer

    def _maybe_connect(self, peer: str) -> None:
        if self.device.closed or not self._connects_to(peer) or peer in self._channels:
            return
        if peer not in self.device.peers:
            return
        self._channels[peer] = self.device.connect(peer, self.psm, mtu=self.mtu)

    def _schedule_retry(self, peer: str) -> None:
        if not self._connects_to(peer) or peer in self._retry_pending or self.device.closed:
            return
        self._retry_pending.add(peer)

        def retry() -> None:
            self._retry_pending.discard(peer)
            self.retries += 1
            self._maybe_connect(peer)

        self.device.timeline.call_at(self.device.now_us() + self.retry_us, retry)
