"""The MCP2150 as the controller firmware sees it: a UART byte stream plus modem lines.

The chip hides IrDA completely: the ATmega128 reads and writes plain bytes, holds off while CTS is deasserted, and
watches CD (carrier detect) to know whether a phone is connected. A pty or an in-memory pipe has no modem lines, so
`HostUart` is the controller's end of the UART *and* carries the lines as attributes (`cts`, `cd`, `dsr`) with an
optional callback on CD changes. Behaviour the firmware must cope with, as on the real chip (datasheet DS21655):
bytes written while the IR link is down are discarded (counted in `host_dropped_link_down`), bytes written while
CTS is deasserted overrun the transmit buffer (counted in `host_overrun`), and received data arrives in bursts of
at most 64 bytes (one IR packet).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from bridge.irda.pacing import Pacer

DATA_SIZE = 64  # the chip's IR data packet size (bytes)
UART_BAUDS = (9600, 19200, 57600, 115200)  # selected by the BAUD0/BAUD1 pins
IR_BAUDS = (9600, 19200, 38400, 57600, 115200)
TX_BUFFER = 4096  # host -> IR bytes buffered; the real chip holds two packets, but the emulated firmware
# writes whole replies without polling CTS, so the default is generous (pass tx_capacity=128 for the chip)
MAX_TURNAROUND_US = 100_000  # the chip may take up to ~100 ms to answer after receiving a packet


@dataclass
class HostCounters:
    host_bytes_in: int = 0  # bytes the controller wrote that were accepted for the IR link
    host_bytes_out: int = 0  # bytes delivered to the controller
    host_dropped_link_down: int = 0  # bytes the controller wrote while CD was deasserted (never delivered)
    host_overrun: int = 0  # bytes written while the transmit buffer was full (CTS deasserted)
    bursts_out: int = 0  # receive bursts (one per IR packet) handed to the controller


class HostUart:
    """The controller's end of the MCP2150 UART: a ByteStream with modem lines as attributes.

    `cts` is True while the chip can take more bytes; `cd` is True while an IR link is up; `dsr` is True once the
    chip is powered and initialised. `on_cd_change(cd: bool)` is called when the link comes up or goes down.
    """

    def __init__(self, tx_capacity: int = TX_BUFFER, uart_baud: int = 115200, paced: bool = False) -> None:
        if uart_baud not in UART_BAUDS:
            raise ValueError(f"MCP2150 UART runs at one of {UART_BAUDS} baud (BAUD0/BAUD1 pins), not {uart_baud}")
        self.tx_capacity = tx_capacity
        self.uart_baud = uart_baud
        self._pacer = Pacer(uart_baud) if paced else None  # chip -> controller
        self._pacer_in = Pacer(uart_baud) if paced else None  # controller -> chip
        self._now_us = 0  # the last `advance` time: when a paced write starts shifting in
        self.counters = HostCounters()
        self.cd = False
        self.dsr = True
        self.closed = False
        self.on_cd_change: Callable[[bool], None] | None = None
        self._to_ir = bytearray()  # written by the controller, waiting for the IR link
        self._to_host: deque[bytes] = deque()  # received bursts, waiting for the controller

    # ByteStream (the controller's side) -------------------------------------------------------------------------

    def write(self, data: bytes) -> int:
        data = bytes(data)
        if not self.cd:
            self.counters.host_dropped_link_down += len(data)
            return len(data)  # a UART accepts the bytes; the chip throws them away
        in_flight = self._pacer_in.queued if self._pacer_in is not None else 0
        room = self.tx_capacity - len(self._to_ir) - in_flight
        take = max(0, min(room, len(data)))
        if self._pacer_in is not None:
            self._pacer_in.push(data[:take], self._now_us)
        else:
            self._to_ir += data[:take]
        self.counters.host_bytes_in += take
        self.counters.host_overrun += len(data) - take
        return len(data)

    def read(self, size: int = -1) -> bytes:
        if not self._to_host:
            return b""  # the controller polls every tick; most ticks nothing has arrived
        out = bytearray()
        while self._to_host and (size < 0 or len(out) < size):
            chunk = self._to_host.popleft()
            take = len(chunk) if size < 0 else min(len(chunk), size - len(out))
            out += chunk[:take]
            if take < len(chunk):
                self._to_host.appendleft(chunk[take:])
        self.counters.host_bytes_out += len(out)
        return bytes(out)

    @property
    def in_waiting(self) -> int:
        return sum(len(c) for c in self._to_host)

    def close(self) -> None:
        self.closed = True

    @property
    def cts(self) -> bool:
        """Clear to send: the transmit buffer has room for a whole IR packet."""
        in_flight = self._pacer_in.queued if self._pacer_in is not None else 0
        return self.tx_capacity - len(self._to_ir) - in_flight >= DATA_SIZE

    # the chip's side ---------------------------------------------------------------------------------------------

    def set_cd(self, up: bool) -> None:
        if up != self.cd:
            self.cd = up
            if not up:  # nothing buffered survives a lost link
                self._to_ir.clear()
                if self._pacer_in is not None:
                    self._pacer_in.clear()
            if self.on_cd_change is not None:
                self.on_cd_change(up)

    def take_for_ir(self, limit: int) -> bytes:
        """Up to `limit` bytes the controller wrote, for the next IR packet."""
        out = bytes(self._to_ir[:limit])
        del self._to_ir[:limit]
        return out

    @property
    def pending_for_ir(self) -> int:
        return len(self._to_ir)

    def deliver(self, data: bytes, now_us: int = 0) -> None:
        """Hand received IR data to the controller in bursts of at most one packet (paced at the UART baud rate
        when pacing is on: the bytes become readable as the chip's UART shifts them out)."""
        if self._pacer is not None:
            self._pacer.push(data, now_us)
            return
        self._queue_bursts(data)

    def advance(self, now_us: int) -> None:
        """Paced mode: move the bytes each UART direction has shifted by `now_us` to the other side."""
        self._now_us = now_us
        if self._pacer is not None:
            self._queue_bursts(self._pacer.release(now_us))
        if self._pacer_in is not None:
            self._to_ir += self._pacer_in.release(now_us)

    def _queue_bursts(self, data: bytes) -> None:
        for i in range(0, len(data), DATA_SIZE):
            self._to_host.append(bytes(data[i : i + DATA_SIZE]))
            self.counters.bursts_out += 1
