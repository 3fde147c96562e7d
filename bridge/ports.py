"""Real ports: ptys and anything pyserial can open, behind the `ByteStream` API.

A pty carries real bytes through the kernel, so a Dynamixel client or a terminal can sit on the other end. In
virtual time the kernel's asynchronous tty buffering would make delivery depend on scheduling, so `PtyEnd.drain`
lets a reader wait until exactly the bytes its peer wrote have arrived: the same seed then gives the same run.
"""

from __future__ import annotations

import errno
import os
import select
import time
import tty

import serial

from bridge.stream import StreamBase


class PtyEnd(StreamBase):
    """One end of a pty (master or slave side) as a non-blocking byte stream."""

    def __init__(self, fd: int, path: str, name: str, drop_when_full: bool = False) -> None:
        super().__init__(name)
        self.fd = fd
        self.path = path
        self.peer: PtyEnd | None = None
        # A device serving an outside client (`maslam controller --pty`) must behave like a UART: what the host
        # does not read is lost and counted, and the device goes on ticking. Waiting instead (the default, for the
        # ptys inside a mission, whose readers drain every tick) blocked the controller forever on a client that
        # stopped reading, SIGTERM included.
        self.drop_when_full = drop_when_full
        self.overruns = 0  # bytes dropped because the other side's buffer was full
        os.set_blocking(fd, False)

    def _write(self, data: bytes) -> int:
        view = memoryview(data)
        sent = 0
        while sent < len(view):
            try:
                sent += os.write(self.fd, view[sent:])
            except BlockingIOError:
                if self.drop_when_full:
                    self.overruns += len(view) - sent
                    return sent
                select.select([], [self.fd], [], 0.05)
        return sent

    def _read(self, size: int, timeout: float) -> bytes:
        if timeout > 0:
            select.select([self.fd], [], [], timeout)
        out = bytearray()
        while size < 0 or len(out) < size:
            try:
                chunk = os.read(self.fd, 4096 if size < 0 else size - len(out))
            except BlockingIOError:
                break
            except OSError as exc:  # the other side closed (EIO on a pty master)
                if exc.errno == errno.EIO:
                    break
                raise
            if not chunk:
                break
            out += chunk
        return bytes(out)

    def drain(self, timeout: float = 5.0) -> bytes:
        """Read until everything the peer end has written so far has arrived (deterministic delivery)."""
        if self.peer is None:
            return self.read()
        want = self.peer.bytes_written - self.bytes_read
        if want <= 0:
            return b""
        out = bytearray(self.read(want))  # usually already there: no select, no clock read
        if len(out) >= want:
            return bytes(out)
        deadline = time.monotonic() + timeout
        while len(out) < want:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{self.name}: {want - len(out)} of {want} bytes never arrived on the pty")
            out += self.read(want - len(out), timeout=min(left, 0.05))
        return bytes(out)

    def _in_waiting(self) -> int:
        r, _, _ = select.select([self.fd], [], [], 0)
        return 1 if r else 0

    def fileno(self) -> int:
        return self.fd

    def _close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


class SerialStream(StreamBase):
    """A pyserial port (a device path or any URL) as a ByteStream: `read()` returns what is there now, which
    pyserial's own `read(-1)` does not."""

    def __init__(self, port: serial.SerialBase, name: str | None = None) -> None:
        super().__init__(name or str(port.port))
        self.port = port

    def _write(self, data: bytes) -> int:
        return self.port.write(data) or 0

    def _read(self, size: int, timeout: float) -> bytes:
        waiting = self.port.in_waiting
        if not waiting and timeout > 0:
            deadline = time.monotonic() + timeout
            while not waiting and time.monotonic() < deadline:
                time.sleep(0.0005)
                waiting = self.port.in_waiting
        if not waiting:
            return b""
        return self.port.read(waiting if size < 0 else min(size, waiting))

    def _in_waiting(self) -> int:
        return self.port.in_waiting

    def fileno(self) -> int | None:
        try:
            return self.port.fileno()
        except Exception:  # URL handlers (loop://, socket://) may have none
            return None

    def _close(self) -> None:
        self.port.close()


def open_pty() -> tuple[int, str]:
    """A new raw pty: (master fd, slave path). Nothing is echoed or translated by the line discipline."""
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    path = os.ttyname(slave)
    os.close(slave)  # clients open the path themselves
    return master, path


def pty_pair(name_a: str = "a", name_b: str = "b") -> tuple[PtyEnd, PtyEnd]:
    """Two connected pty ends (master, slave), both open in this process, raw and non-blocking."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    path = os.ttyname(slave)
    a = PtyEnd(master, path, f"{name_a}->{name_b}")
    b = PtyEnd(slave, path, f"{name_b}->{name_a}")
    a.peer, b.peer = b, a
    return a, b


def open_serial(url: str, baudrate: int = 1_000_000, timeout: float = 0.0) -> SerialStream:
    """Open a device path or any pyserial URL (`loop://`, `socket://`, `spy://`, ...) as a stream."""
    return SerialStream(serial.serial_for_url(url, baudrate=baudrate, timeout=timeout), url)
