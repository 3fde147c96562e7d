"""The L2CAP channel state machine: signalling requests and responses (Core 2.0 Vol 3 Part A §4, §6).

A mixin of `BluetoothDevice`, kept apart so the state machine reads like the specification: connect (Connection
Request/Response), configure each direction (Configure Request with the MTU option, Configure Response), and
disconnect, each request with an identifier and an RTX timer. It relies on the device for `_transmit`,
`_emit`, `_alloc_cid`, the channel table and the timeline.
"""

from __future__ import annotations

from collections.abc import Callable

from . import constants as c
from . import frames as f
from .channel import Channel, Connected, ConnectFailed, Disconnected


class ChannelSignalling:
    """Channel set-up, configuration and tear-down on the signalling channel (CID 0x0001)."""

    def _signal(self, peer: str, cmd: f.SignalCommand) -> None:
        self._transmit(peer, f.basic_frame(c.SIGNALLING_CID, f.encode_command(cmd)))

    def _request(self, ch: Channel, make: Callable[[int], f.SignalCommand]) -> None:
        """Send a signalling request with a fresh identifier and an RTX timer."""
        ident = next(self._idents)
        while ident in self._pending:
            ident = next(self._idents)
        timer = self.timeline.call_at(self.now_us() + self.model.signalling_timeout_us,
                                      lambda: self._request_timeout(ident))
        self._pending[ident] = (ch, timer)
        self._signal(ch.peer, make(ident))

    def _request_timeout(self, ident: int) -> None:
        entry = self._pending.pop(ident, None)
        if entry is None:
            return
        self.counters.signalling_timeouts += 1
        self._fail(entry[0], c.KErrL2CAPRequestTimeout)

    def _answered(self, ident: int, peer: str) -> Channel | None:
        entry = self._pending.get(ident)
        if entry is None or entry[0].peer != peer:
            return None
        del self._pending[ident]
        entry[1].cancel()
        return entry[0]

    def _fail(self, ch: Channel, reason: int) -> None:
        """End a channel: an open one reports Disconnected, an outgoing one being set up ConnectFailed."""
        if ch.state == "closed":
            return
        was_open = ch.state == "open"
        ch.state = "closed"
        ch.error = reason
        if was_open:
            self._emit(Disconnected(self.now_us(), ch, reason))
        elif not ch.incoming:
            self._emit(ConnectFailed(self.now_us(), ch, reason))

    def _close_channel(self, ch: Channel) -> None:
        if ch.state == "closed":
            return
        if ch.remote_cid is not None and ch.state in ("config", "open"):
            local, remote = ch.local_cid, ch.remote_cid
            self._request(ch, lambda ident: f.DisconnectionReq(ident, remote, local))
        ch.state = "closed"
        ch.error = c.KErrNone

    def _start_connection(self, ch: Channel) -> None:
        ch.state = "connecting"
        self._request(ch, lambda ident: f.ConnectionReq(ident, ch.psm, ch.local_cid))

    def _send_config(self, ch: Channel) -> None:
        remote, mtu = ch.remote_cid, ch.incoming_mtu
        self._request(ch, lambda ident: f.ConfigureReq(ident, remote, mtu))

    def _maybe_open(self, ch: Channel) -> None:
        if ch.state == "config" and ch._local_configured and ch._peer_configured:
            ch.state = "open"
            self._emit(Connected(self.now_us(), ch))

    def _channel_for(self, peer: str, local_cid: int) -> Channel | None:
        ch = self._channels.get(local_cid)
        return ch if ch is not None and ch.peer == peer and ch.state != "closed" else None

    def _on_command(self, peer: str, cmd: f.SignalCommand) -> None:
        if isinstance(cmd, f.ConnectionReq):
            listener = self._listeners.get(cmd.psm)
            if listener is None:
                self._signal(peer, f.ConnectionRsp(cmd.ident, 0, cmd.scid, c.CONN_REFUSED_PSM))
                return
            ch = Channel(self, peer, cmd.psm, self._alloc_cid(), listener.mtu, incoming=True)
            ch.remote_cid = cmd.scid
            ch.state = "config"
            self._channels[ch.local_cid] = ch
            self._signal(peer, f.ConnectionRsp(cmd.ident, ch.local_cid, cmd.scid, c.CONN_SUCCESS))
            self._send_config(ch)
        elif isinstance(cmd, f.ConnectionRsp):
            if cmd.result == c.CONN_PENDING:
                return
            ch = self._answered(cmd.ident, peer)
            if ch is None or ch.local_cid != cmd.scid or ch.state != "connecting":
                return
            if cmd.result != c.CONN_SUCCESS:
                self._fail(ch, c.KErrCouldNotConnect if cmd.result == c.CONN_REFUSED_PSM
                           else c.KErrL2CAPAccessRequestDenied)
                return
            ch.remote_cid = cmd.dcid
            ch.state = "config"
            self._send_config(ch)
        elif isinstance(cmd, f.ConfigureReq):
            ch = self._channel_for(peer, cmd.dcid)
            if ch is None:
                self._signal(peer, f.CommandReject(cmd.ident, c.REJECT_INVALID_CID))
                return
            mtu = c.DEFAULT_MTU if cmd.mtu is None else cmd.mtu
            if mtu < c.MIN_MTU:
                self._signal(peer, f.ConfigureRsp(cmd.ident, ch.remote_cid or 0, c.CONF_UNACCEPTABLE, c.MIN_MTU))
                return
            ch.outgoing_mtu = mtu
            ch._peer_configured = True
            self._signal(peer, f.ConfigureRsp(cmd.ident, ch.remote_cid or 0, c.CONF_SUCCESS))
            self._maybe_open(ch)
        elif isinstance(cmd, f.ConfigureRsp):
            ch = self._answered(cmd.ident, peer)
            if ch is None or ch.state != "config":
                return
            if cmd.result == c.CONF_SUCCESS:
                ch._local_configured = True
                self._maybe_open(ch)
            elif cmd.result == c.CONF_UNACCEPTABLE and cmd.mtu is not None and c.MIN_MTU <= cmd.mtu <= c.MAX_MTU:
                ch.incoming_mtu = cmd.mtu
                self._send_config(ch)
            else:
                self._fail(ch, c.KErrL2CAPBadResponse)
        elif isinstance(cmd, f.DisconnectionReq):
            ch = self._channel_for(peer, cmd.dcid)
            if ch is None or ch.remote_cid != cmd.scid:
                self._signal(peer, f.CommandReject(cmd.ident, c.REJECT_INVALID_CID))
                return
            self._signal(peer, f.DisconnectionRsp(cmd.ident, cmd.dcid, cmd.scid))
            for ident, (pch, timer) in list(self._pending.items()):
                if pch is ch:
                    timer.cancel()
                    del self._pending[ident]
            self._fail(ch, c.KErrL2PeerDisconnected)
        elif isinstance(cmd, f.DisconnectionRsp):
            self._answered(cmd.ident, peer)
        elif isinstance(cmd, f.CommandReject):
            ch = self._answered(cmd.ident, peer)
            if ch is not None:
                self._fail(ch, c.KErrL2CAPBadResponse)
