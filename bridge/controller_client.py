"""A phonelink request/reply client over any serial port (pty, USB adapter, pyserial URL), with timeouts and retries.

Why retries are safe here: the deploy operations (ERASE, WRITE at an offset, VERIFY, READ, HELLO) are idempotent
until COMMIT, so a lost request or reply is simply sent again; callers that are not idempotent (COMMIT, REBOOT)
pass `retries=0` and check the outcome themselves. Replies are paired with requests by seq, so a late reply to an
earlier attempt is recognised and dropped instead of being taken for the answer to the next request. Events
(MOTION_DONE, ALARM) are kept in `events`; Dynamixel bytes and garbage are skipped by the message parser.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass

from bridge import phonelink as pl
from bridge.errors import DeviceError
from bridge.phonelink import Message, MsgType

log = logging.getLogger(__name__)

EVENT_TYPES = {MsgType.MOTION_DONE, MsgType.ALARM}


class ClientError(DeviceError):
    """Base of everything the client reports; the message says which request and what happened."""


class NoReply(ClientError):
    """The device did not answer (nothing at all, or nothing intact) within the timeout, after every retry."""


class Refused(ClientError):
    """The device answered with an ERROR message."""

    def __init__(self, request: Message, reply: pl.ErrorReply) -> None:
        self.reply = reply
        super().__init__(f"{request.name()} refused: {reply.code_name()} ({reply.detail})")


@dataclass
class ClientCounters:
    requests: int = 0
    retries: int = 0
    timeouts: int = 0
    stale_replies: int = 0
    echoes: int = 0
    events: int = 0


class PhonelinkClient:
    """Request/reply over a pyserial-like port object (`write`, `read(n)`, `in_waiting`, `close`)."""

    def __init__(self, port: object, timeout_s: float = 0.5, retries: int = 2) -> None:
        self.port = port
        self.timeout_s = timeout_s
        self.retries = retries
        self.parser = pl.MessageParser()
        self.events: list[Message] = []
        self._pending: deque[Message] = deque()
        self.counters = ClientCounters()
        self._seq = 0

    @classmethod
    def open(cls, url: str, timeout_s: float = 0.5, retries: int = 2) -> PhonelinkClient:
        """Open a path or pyserial URL; OSError/ValueError (pyserial's SerialException is an OSError) if it fails."""
        import serial

        port = serial.serial_for_url(url, baudrate=1_000_000, timeout=0, write_timeout=2)
        return cls(port, timeout_s, retries)

    def close(self) -> None:
        self.port.close()

    def __enter__(self) -> PhonelinkClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def next_seq(self) -> int:
        self._seq = self._seq % 255 + 1
        return self._seq

    def _read_some(self, deadline: float) -> bytes:
        waiting = self.port.in_waiting
        if waiting:
            return self.port.read(waiting)
        time.sleep(min(0.0005, max(0.0, deadline - time.monotonic())))
        return b""

    def request(self, msg_type: int, payload: bytes = b"", *, retries: int | None = None,
                timeout_s: float | None = None) -> Message:
        """Send one request and return its reply (any type except ERROR, which raises Refused)."""
        tries = 1 + (self.retries if retries is None else retries)
        timeout = self.timeout_s if timeout_s is None else timeout_s
        self.counters.requests += 1
        seq = self.next_seq()
        request = Message(msg_type, seq, payload)
        frame = request.encode()
        for attempt in range(tries):
            if attempt:
                self.counters.retries += 1
                log.info("%s seq %d: no reply, retry %d", request.name(), seq, attempt)
            self.port.write(frame)
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                self._pending.extend(self.parser.feed(self._read_some(deadline)))
                while self._pending:  # what arrived after the reply stays queued for the next request
                    reply = self._pending.popleft()
                    if reply.type < MsgType.ERROR:  # a request type: our own frame echoed by a loopback/adapter
                        self.counters.echoes += 1
                    elif reply.type in EVENT_TYPES:
                        self.counters.events += 1
                        self.events.append(reply)
                    elif reply.seq != seq:
                        self.counters.stale_replies += 1
                    elif reply.type == MsgType.ERROR:
                        raise Refused(request, pl.decode_error(reply))
                    else:
                        return reply
            self.counters.timeouts += 1
        raise NoReply(f"{request.name()}: no reply within {timeout * 1000:.0f} ms ({tries} attempt(s))")

    def expect(self, reply: Message, msg_type: int, request_name: str) -> Message:
        if reply.type != msg_type:
            raise ClientError(f"{request_name}: expected {MsgType(msg_type).name}, got {reply.name()}")
        return reply

    # ------------------------------------------------------------------------------------ typed requests
    def hello(self, **kw: object) -> pl.Identity:
        reply = self.expect(self.request(MsgType.HELLO, **kw), MsgType.IDENTITY, "HELLO")
        return pl.decode_identity(reply)

    def ack(self, msg_type: int, payload: bytes = b"", **kw: object) -> None:
        reply = self.request(msg_type, payload, **kw)
        self.expect(reply, MsgType.ACK, MsgType(msg_type).name)


# ------------------------------------------------------------------------------------------ dynamixel_sdk port
def sdk_port(url: str, baudrate: int = 1_000_000, latency_ms: float | None = None) -> object:
    """An opened dynamixel_sdk PortHandler for a path or pyserial URL.

    The official PortHandler opens only device paths (`serial.Serial(path)`); this subclass opens through
    `serial.serial_for_url` so `socket://`, `rfc2217://` and `spy://` work too. `latency_ms` replaces the SDK's
    USB latency allowance (16 ms, sized for an FTDI default latency timer) when given: a U2D2 set to 1 ms, or a pty,
    answers far sooner, and a scan of absent ids waits this long for each.
    """
    import serial
    from dynamixel_sdk import PortHandler

    class UrlPortHandler(PortHandler):
        def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802 - the SDK's name
            if self.is_open:
                self.closePort()
            self.ser = serial.serial_for_url(self.port_name, baudrate=self.baudrate, timeout=0)
            self.is_open = True
            self.ser.reset_input_buffer()
            self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
            return True

        def readPort(self, length: int) -> bytes:  # noqa: N802 - the SDK's name
            # The SDK polls this in a tight loop while it waits for a reply; yielding the CPU for a moment when
            # nothing is there lets the device (an emulator on the same small machine) run and answer sooner.
            if not self.ser.in_waiting:
                time.sleep(0.0002)
            return self.ser.read(length)

        def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 - the SDK's name
            if latency_ms is None:
                super().setPacketTimeout(packet_length)
                return
            self.packet_start_time = self.getCurrentTime()
            self.packet_timeout = self.tx_time_per_byte * packet_length + 2 * latency_ms + 2.0

    port = UrlPortHandler(url)
    try:
        ok = port.openPort() and port.setBaudRate(baudrate)
    except (OSError, ValueError) as exc:
        raise ClientError(f"{url}: cannot open: {exc}") from None
    if not ok:
        raise ClientError(f"{url}: cannot set {baudrate} bps")
    return port
