"""What the application handles: channels, listeners, events, errors and counters of an emulated radio.

Kept apart from the device so that the app-facing vocabulary reads on one page; the device (device.py) is the
only thing that creates these objects and changes a channel's state.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

from bridge.errors import LinkError

from . import constants as c

if TYPE_CHECKING:
    from .device import BluetoothDevice


class L2capError(LinkError):
    """A Symbian-style failure: `code` is the KErr value an S60 application would get."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(f"{message} ({c.error_name(code)} {code})")
        self.code = code


class VirtualSyncError(LinkError, RuntimeError):
    """In virtual time, a message due for delivery never physically arrived through Zenoh (sessions not linked?)."""


def validate_psm(psm: int) -> int:
    """User PSMs: 0x1001..0xFFFF, least significant octet odd and most significant octet even (Core Vol 3 A §4.2)."""
    if not isinstance(psm, int) or isinstance(psm, bool):
        raise L2capError(c.KErrArgument, f"PSM {psm!r}: expected an integer")
    if not c.FIRST_USER_PSM <= psm <= c.LAST_PSM:
        raise L2capError(c.KErrArgument, f"PSM 0x{psm:X}: user PSMs are 0x{c.FIRST_USER_PSM:04X}..0xFFFF")
    if psm & 0x0001 == 0 or psm & 0x0100:
        raise L2capError(c.KErrArgument, f"PSM 0x{psm:04X}: low octet must be odd and high octet even")
    return psm


def validate_mtu(mtu: int) -> int:
    if not isinstance(mtu, int) or isinstance(mtu, bool) or not c.MIN_MTU <= mtu <= c.MAX_MTU:
        raise L2capError(c.KErrArgument, f"MTU {mtu!r}: must be an integer {c.MIN_MTU}..{c.MAX_MTU}")
    return mtu


# --- events


@dataclass(frozen=True)
class PeerFound:
    t_us: int
    addr: str
    name: str


@dataclass(frozen=True)
class PeerLost:
    t_us: int
    addr: str


@dataclass(frozen=True)
class Connected:
    t_us: int
    channel: Channel


@dataclass(frozen=True)
class ConnectFailed:
    t_us: int
    channel: Channel
    error: int


@dataclass(frozen=True)
class SduReceived:
    t_us: int
    channel: Channel
    data: bytes


@dataclass(frozen=True)
class Disconnected:
    t_us: int
    channel: Channel
    reason: int


Event = PeerFound | PeerLost | Connected | ConnectFailed | SduReceived | Disconnected


@dataclass
class L2capCounters:
    """What went wrong (or had to wait), per device."""

    malformed_envelopes: int = 0
    wrong_destination: int = 0
    from_unknown_peer: int = 0
    malformed_frames: int = 0
    unknown_cid: int = 0
    oversize_sdus_dropped: int = 0
    frames_held_out_of_range: int = 0
    sent_to_absent_peer: int = 0
    signalling_timeouts: int = 0
    sdus_sent: int = 0
    sdus_received: int = 0

    def as_dict(self) -> dict[str, int]:
        return {fl.name: getattr(self, fl.name) for fl in fields(self)}


# --- channels and links


class Channel:
    """One L2CAP connection-oriented channel, seen from one end."""

    def __init__(self, device: BluetoothDevice, peer: str, psm: int, local_cid: int, mtu: int, incoming: bool):
        self.device = device
        self.peer = peer
        self.psm = psm
        self.local_cid = local_cid
        self.remote_cid: int | None = None
        self.incoming_mtu = mtu  # the largest SDU we accept (announced to the peer)
        self.outgoing_mtu: int | None = None  # the largest SDU the peer accepts (learned from its ConfigureReq)
        self.incoming = incoming
        self.state = "paging"  # paging -> connecting -> config -> open -> closed
        self.error: int | None = None
        self._local_configured = False
        self._peer_configured = False

    @property
    def is_open(self) -> bool:
        return self.state == "open"

    @property
    def best_outgoing_mtu(self) -> int | None:
        """What Symbian reports as the outbound MTU "for best performance": at most 668 (two DH5 payloads)."""
        return None if self.outgoing_mtu is None else min(self.outgoing_mtu, c.SYMBIAN_BEST_OUTBOUND_MTU)

    def send(self, data: bytes) -> None:
        """Send one SDU (boundaries are preserved); raises L2capError(KErrTooBig) over the peer's MTU."""
        self.device._send_sdu(self, data)

    def close(self) -> None:
        self.device._close_channel(self)

    def __repr__(self) -> str:
        return (
            f"Channel({self.device.addr}->{self.peer} psm=0x{self.psm:04X} cid=0x{self.local_cid:04X} "
            f"rcid={self.remote_cid} {self.state} in_mtu={self.incoming_mtu} out_mtu={self.outgoing_mtu})"
        )


@dataclass
class Listener:
    device: BluetoothDevice
    psm: int
    mtu: int

    def close(self) -> None:
        self.device._listeners.pop(self.psm, None)
