"""The phone <-> controller infrared link as the rest of maslam uses it.

    phone_app --send(bytes)--> PhoneLink ==SIR frames on a ByteStream (pty)==> Mcp2150Link --HostUart--> Controller
    phone_app <--recv()------- PhoneLink <================================== Mcp2150Link <--HostUart-- Controller

Nothing here runs by itself: in a single-process virtual-time run the owner calls `phone.pump(now_us)` and
`chip.pump(now_us)` once per step (any step works; 1-8 ms is typical), in that order, before the controller's
tick. Each pump reads what arrived on its wire, runs the link state machine and writes its answer. See
docs/irda.md for the full picture.
"""

from __future__ import annotations

import logging

from bridge.irda import sir
from bridge.irda.mcp2150 import DATA_SIZE, HostUart
from bridge.phonelink import Message, MessageParser
from bridge.stream import ByteStream

log = logging.getLogger(__name__)

UI_ADDRESS = 0xFF  # broadcast address with C/R set
UI_CONTROL = 0x03


def read_wire(wire: ByteStream) -> bytes:
    """Everything the peer has written so far: ptys are drained exactly so that virtual-time runs repeat."""
    drain = getattr(wire, "drain", None)
    return drain() if drain is not None else wire.read()


class PhoneLink:
    """The phone's end (the IrDA primary)."""

    def __init__(self, wire: ByteStream, data_size: int = DATA_SIZE) -> None:
        self.wire = wire
        self.data_size = data_size
        self.rx = sir.SirReceiver(max_frame=data_size + 2)
        self.parser = MessageParser()
        self._tx = bytearray()
        self._rx = bytearray()

    @property
    def connected(self) -> bool:
        return True

    def send(self, data: bytes) -> None:
        """Queue application bytes (usually one encoded phonelink Message) for the controller."""
        self._tx += data

    def recv(self) -> bytes:
        """All bytes that arrived from the controller since the last call."""
        out = bytes(self._rx)
        self._rx.clear()
        return out

    def messages(self) -> list[Message]:
        """Phonelink messages that arrived from the controller since the last call."""
        return self.parser.feed(self.recv())

    def pump(self, now_us: int) -> None:
        for frame in self.rx.feed(read_wire(self.wire)):
            if len(frame) >= 2 and frame[1] == UI_CONTROL:
                self._rx += frame[2:]
        while self._tx:
            chunk = bytes(self._tx[: self.data_size])
            del self._tx[: self.data_size]
            self.wire.write(sir.wrap(bytes([UI_ADDRESS, UI_CONTROL]) + chunk))


class Mcp2150Link:
    """The MCP2150's end (the IrDA secondary); `host` is the UART the controller reads and writes."""

    def __init__(self, wire: ByteStream, host: HostUart | None = None) -> None:
        self.wire = wire
        self.host = host if host is not None else HostUart()
        self.rx = sir.SirReceiver(max_frame=DATA_SIZE + 2)
        self.host.set_cd(True)

    @property
    def connected(self) -> bool:
        return self.host.cd

    def pump(self, now_us: int) -> None:
        for frame in self.rx.feed(read_wire(self.wire)):
            if len(frame) >= 2 and frame[1] == UI_CONTROL:
                self.host.deliver(frame[2:])
        while self.host.pending_for_ir:
            chunk = self.host.take_for_ir(DATA_SIZE)
            self.wire.write(sir.wrap(bytes([UI_ADDRESS, UI_CONTROL]) + chunk))
