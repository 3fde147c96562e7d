"""Bluetooth-like L2CAP channels between emulated phones, carried by real Zenoh sessions.

Start with `BluetoothDevice` (one per phone); `docs/l2cap.md` describes the model and the API.
"""

from . import constants
from .channel import (
    Channel,
    Connected,
    ConnectFailed,
    Disconnected,
    Event,
    L2capCounters,
    L2capError,
    Listener,
    PeerFound,
    PeerLost,
    SduReceived,
    VirtualSyncError,
    validate_mtu,
    validate_psm,
)
from .constants import error_name
from .device import BluetoothDevice
from .link_model import LinkModel

__all__ = [
    "BluetoothDevice",
    "Channel",
    "ConnectFailed",
    "Connected",
    "Disconnected",
    "Event",
    "L2capCounters",
    "L2capError",
    "LinkModel",
    "Listener",
    "PeerFound",
    "PeerLost",
    "SduReceived",
    "VirtualSyncError",
    "constants",
    "error_name",
    "validate_mtu",
    "validate_psm",
]
