"""The phone <-> controller infrared link as the rest of maslam uses it.

    phone_app --send(bytes)--> PhoneLink ==SIR frames on a ByteStream (pty)==> Mcp2150Link --HostUart--> Controller
    phone_app <--recv()------- PhoneLink <================================== Mcp2150Link <--HostUart-- Controller

Nothing here runs by itself. In a single-process virtual-time run the owner calls, once per step (1 ms is a good
step; anything up to the idle poll interval works),

    phone.pump(now_us); chip.pump(now_us); controller.tick(now_us)

Each pump reads everything its peer wrote (a pty is drained exactly, so runs repeat), feeds the SIR receiver and
the IrLAP station, runs the station's timers and writes the frames it produced (through the optional pacer).
`IrdaPair` bundles the usual wiring: a pty pair, optional seeded faults, both endpoints. See docs/irda.md.
"""

from __future__ import annotations

import logging

import numpy as np

from bridge.irda import sir
from bridge.irda.faults import FaultyStream, WireFaults
from bridge.irda.irlap import (
    DATA_SIZES,
    IrlapCounters,
    LinkEvent,
    Primary,
    PrimaryTiming,
    Qos,
    Secondary,
    SecondaryTiming,
)
from bridge.irda.mcp2150 import DATA_SIZE, IR_BAUDS, MAX_TURNAROUND_US, HostUart
from bridge.irda.pacing import Pacer
from bridge.phonelink import Message, MessageParser
from bridge.ports import pty_pair
from bridge.stream import ByteStream, memory_pair

log = logging.getLogger(__name__)

HOST_RX_LIMIT = 4096  # bytes waiting for the controller before the chip answers RNR


def read_wire(wire: ByteStream) -> bytes:
    """Everything the peer has written so far: ptys are drained exactly so that virtual-time runs repeat."""
    drain = getattr(wire, "drain", None)
    return drain() if drain is not None else wire.read()


def device_address(seed: int, salt: int) -> int:
    """A random 32-bit IrDA device address (never 0 or broadcast), reproducible from the seed."""
    return int(np.random.default_rng([seed, salt]).integers(1, 0xFFFFFFFF))


class _Endpoint:
    """Wire plumbing common to both ends: SIR in, station, SIR out (paced or not)."""

    def __init__(self, wire: ByteStream, station: Primary | Secondary, max_frame: int, paced: bool) -> None:
        self.wire = wire
        self._read_wire = getattr(wire, "drain", None) or wire.read  # read_wire's choice, made once
        self.station = station
        self.rx = sir.SirReceiver(max_frame=max_frame)
        self.pacer = Pacer(station.baud) if paced else None
        self.bytes_out = 0

    @property
    def connected(self) -> bool:
        return self.station.connected

    @property
    def counters(self) -> IrlapCounters:
        return self.station.counters

    def _exchange(self, now_us: int) -> list[LinkEvent]:
        station = self.station
        data = self._read_wire()
        if data:
            out: list[bytes] = []
            for frame in self.rx.feed(data):
                out += station.feed(frame, now_us)
            out += station.tick(now_us)
        else:  # most ticks: nothing arrived, only the station's timers run
            out = station.tick(now_us)
        if out or self.pacer is not None:  # `_transmit` returns at once on no frames and no pacer
            self._transmit(out, now_us)
        if not station.events:  # `pop_events` with nothing to pop: an empty list either way
            return []
        return station.pop_events()

    def _transmit(self, frames: list[bytes], now_us: int) -> None:
        if not frames and (self.pacer is None or not self.pacer.queued):
            return
        if len(frames) == 1:  # one frame (a poll, an answer): its SIR bytes are the join of one
            data = sir.wrap(frames[0], self.station.xbofs)
        else:
            xbofs = self.station.xbofs
            data = b"".join([sir.wrap(f, xbofs) for f in frames])
        if self.pacer is not None:
            self.pacer.set_baud(self.station.baud)
            self.pacer.push(data, now_us)
            data = self.pacer.release(now_us)
        if data:
            self.bytes_out += len(data)
            self.wire.write(data)


class PhoneLink(_Endpoint):
    """The phone's end (the IrDA primary): discovers the MCP2150, connects, and carries a byte stream.

    Bytes passed to `send` wait while the link is down and go out once connected; bytes in flight when the link
    is lost are discarded (counted in `counters.bytes_discarded`), as a phone socket would lose them.
    """

    def __init__(self, wire: ByteStream, *, seed: int = 0, address: int | None = None, nickname: str = "Nokia 5500",
                 link_disconnect_s: int = 3, window: int = 7, data_size: int = 2048, paced: bool = False,
                 timing: PrimaryTiming | None = None) -> None:
        if data_size not in DATA_SIZES:
            raise ValueError(f"data_size must be one of {DATA_SIZES}, got {data_size}")
        qos = Qos.station(link_disconnect_s=link_disconnect_s, window=window, data_size=data_size)
        station = Primary(address or device_address(seed, 0x50), nickname, qos, timing=timing)
        super().__init__(wire, station, data_size + 2, paced)
        self.parser = MessageParser()
        self.events: list[LinkEvent] = []

    def send(self, data: bytes) -> None:
        """Queue application bytes (usually one encoded phonelink Message) for the controller."""
        self.station.send(bytes(data))

    def send_message(self, msg: Message) -> None:
        self.send(msg.encode())

    def recv(self) -> bytes:
        """All bytes that arrived from the controller since the last call, in order, each exactly once."""
        return self.station.recv()

    def messages(self) -> list[Message]:
        """Phonelink messages that arrived from the controller since the last call."""
        return self.parser.feed(self.recv())

    def disconnect(self) -> None:
        self.station.disconnect()

    def connect(self) -> None:
        self.station.connect()

    def pop_events(self) -> list[LinkEvent]:
        out, self.events = self.events, []
        return out

    def pump(self, now_us: int) -> None:
        for event in self._exchange(now_us):
            self.events.append(event)


class Mcp2150Link(_Endpoint):
    """The MCP2150's end (the IrDA secondary); `host` is the UART the controller reads and writes.

    `host.cd` follows the IR link; `host.cts` says the chip can take another packet's worth of bytes.
    `turnaround_us` is the chip's answer delay after a poll: an int, or a (min, max) range drawn per answer from
    the seed (the real chip takes up to ~100 ms).
    """

    def __init__(self, wire: ByteStream, *, seed: int = 1, address: int | None = None, nickname: str = "MCP2150",
                 uart_baud: int = 115200, ir_bauds: tuple[int, ...] = IR_BAUDS, window: int = 1,
                 turnaround_us: int | tuple[int, int] = 5_000, host: HostUart | None = None,
                 paced: bool = False) -> None:
        qos = Qos.station(bauds=ir_bauds, data_size=DATA_SIZE, window=window,
                          max_turnaround_ms=MAX_TURNAROUND_US // 1000, link_disconnect_s=40)
        low, high = (turnaround_us, turnaround_us) if isinstance(turnaround_us, int) else turnaround_us
        if not 0 <= low <= high <= MAX_TURNAROUND_US:
            raise ValueError(f"turnaround must lie in 0..{MAX_TURNAROUND_US} us, got {turnaround_us}")
        station = Secondary(address or device_address(seed, 0x4D), nickname, qos, timing=SecondaryTiming(high))
        station.rx_limit = 2 * DATA_SIZE
        station.tx_data_cap = DATA_SIZE  # the chip's packets are 64 bytes both ways
        station.tx_window_cap = window
        super().__init__(wire, station, DATA_SIZE + 2, paced)
        self.host = host if host is not None else HostUart(uart_baud=uart_baud, paced=paced)
        self._turnaround = (low, high)
        self._rng = np.random.default_rng([seed, 0x7A])

    def pump(self, now_us: int) -> None:
        station, host = self.station, self.host
        unpaced = host._pacer is None and host._pacer_in is None  # `advance` then only sets the time
        if unpaced:
            host._now_us = now_us
        else:
            host.advance(now_us)
        if self._turnaround[0] != self._turnaround[1]:
            station.timing.turnaround_us = int(self._rng.integers(self._turnaround[0], self._turnaround[1] + 1))
        if host.pending_for_ir and station.params is not None:  # `connected`, after the cheaper test
            room = min(station.params.tx_window, station.tx_window_cap) * DATA_SIZE - len(station.pending)
            if room > 0:
                station.send(host.take_for_ir(room))
        for event in self._exchange(now_us):
            host.set_cd(event.kind == "up")
        if station.received and host.in_waiting < HOST_RX_LIMIT:
            host.deliver(station.recv(), now_us)
        if not unpaced:
            host.advance(now_us)


class HostRelay:
    """Carries the chip's UART to another ByteStream, e.g. a pty a controller in another process has open.

    A pty has no modem lines, so the far side cannot see CTS or CD: bytes it writes while the link is down are
    dropped and counted by the HostUart exactly as on the chip, and CD/CTS stay readable on `host` here.
    Call `pump()` after `Mcp2150Link.pump` (or on its own in a wall-time loop).
    """

    def __init__(self, host: HostUart, port: ByteStream) -> None:
        self.host = host
        self.port = port
        self.bytes_to_port = 0
        self.bytes_from_port = 0

    def pump(self) -> None:
        incoming = read_wire(self.port)
        if incoming:
            self.bytes_from_port += len(incoming)
            self.host.write(incoming)
        outgoing = self.host.read()
        if outgoing:
            self.bytes_to_port += len(outgoing)
            self.port.write(outgoing)


class IrdaPair:
    """The usual wiring: phone and chip on two ends of a pty (or an in-memory pair), with optional faults.

    `pump(now_us)` pumps both ends in the right order; `close()` closes the wires.
    """

    def __init__(self, *, seed: int = 0, faults: WireFaults | None = None, paced: bool = False, use_pty: bool = True,
                 phone_options: dict | None = None, chip_options: dict | None = None) -> None:
        a, b = pty_pair("phone", "mcp2150") if use_pty else memory_pair("phone", "mcp2150")
        self.ends = (a, b)
        self.faults = faults
        wire_a: ByteStream = a
        wire_b: ByteStream = b
        if faults is not None:
            wire_a, wire_b = faults.wrap(a), faults.wrap(b)
        self.phone = PhoneLink(wire_a, seed=seed, paced=paced, **(phone_options or {}))
        self.chip = Mcp2150Link(wire_b, seed=seed + 1, paced=paced, **(chip_options or {}))

    @property
    def host(self) -> HostUart:
        return self.chip.host

    def pump(self, now_us: int) -> None:
        self.phone.pump(now_us)
        self.chip.pump(now_us)

    def run(self, start_us: int, end_us: int, step_us: int = 1000) -> None:
        """Pump both ends every `step_us` from `start_us` up to (not including) `end_us`."""
        for t in range(start_us, end_us, step_us):
            self.pump(t)

    def close(self) -> None:
        for end in self.ends:
            end.close()


__all__ = ["FaultyStream", "HostRelay", "IrdaPair", "Mcp2150Link", "PhoneLink", "WireFaults", "read_wire"]
