"""Byte streams: the one interface every wire in maslam is carried by.

Protocol engines (the Dynamixel bus server, the SIR parser, IrLAP) never touch a port: bytes are pushed into them
with `feed()` and they return bytes to send, as in the Linux IrDA wrapper. The objects here carry those bytes: an
in-memory pair for single-process runs, and (in `bridge.ports`) ptys and pyserial ports. All of them have the
same small API as `serial.Serial`: `write(data)`, `read(size)` returning what is there now (never blocking for
long), `in_waiting`, `close()`.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Protocol, runtime_checkable

Tap = Callable[[str, bytes], None]  # (direction "a->b" / "b->a", data)


@runtime_checkable
class ByteStream(Protocol):
    def write(self, data: bytes) -> int: ...

    def read(self, size: int = -1) -> bytes: ...

    @property
    def in_waiting(self) -> int: ...

    def close(self) -> None: ...


class StreamClosedError(OSError):
    """Raised by a write to a stream whose peer or self has been closed."""


class _Buffer:
    def __init__(self) -> None:
        self.chunks: deque[bytes] = deque()
        self.size = 0
        self.lock = threading.Lock()
        self.ready = threading.Condition(self.lock)


class MemoryStream:
    """One end of an in-memory byte pipe; made in pairs by `memory_pair`."""

    def __init__(self, inbox: _Buffer, outbox: _Buffer, name: str, tap: Tap | None) -> None:
        self._inbox = inbox
        self._outbox = outbox
        self.name = name
        self._tap = tap
        self.closed = False
        self.peer: MemoryStream | None = None
        self.bytes_written = 0
        self.bytes_read = 0

    def write(self, data: bytes) -> int:
        if self.closed or (self.peer is not None and self.peer.closed):
            raise StreamClosedError(f"write on closed stream {self.name}")
        data = bytes(data)
        if not data:
            return 0
        with self._outbox.ready:
            self._outbox.chunks.append(data)
            self._outbox.size += len(data)
            self._outbox.ready.notify_all()
        self.bytes_written += len(data)
        if self._tap is not None:
            self._tap(self.name, data)
        return len(data)

    def read(self, size: int = -1, timeout: float = 0.0) -> bytes:
        """Return up to `size` bytes (all when -1) that are there now, waiting at most `timeout` s for the first."""
        with self._inbox.ready:
            if not self._inbox.size and timeout > 0:
                self._inbox.ready.wait(timeout)
            out = bytearray()
            while self._inbox.chunks and (size < 0 or len(out) < size):
                chunk = self._inbox.chunks.popleft()
                take = len(chunk) if size < 0 else min(len(chunk), size - len(out))
                out += chunk[:take]
                if take < len(chunk):
                    self._inbox.chunks.appendleft(chunk[take:])
            self._inbox.size -= len(out)
        self.bytes_read += len(out)
        return bytes(out)

    @property
    def in_waiting(self) -> int:
        return self._inbox.size

    def close(self) -> None:
        self.closed = True


def memory_pair(name_a: str = "a", name_b: str = "b", tap: Tap | None = None) -> tuple[MemoryStream, MemoryStream]:
    """Two connected in-memory streams; `tap(direction, data)` sees every write (for traces and tests)."""
    a_to_b, b_to_a = _Buffer(), _Buffer()
    a = MemoryStream(b_to_a, a_to_b, f"{name_a}->{name_b}", tap)
    b = MemoryStream(a_to_b, b_to_a, f"{name_b}->{name_a}", tap)
    a.peer, b.peer = b, a
    return a, b


class TapStream:
    """Wraps any ByteStream and shows every byte written through it to `tap(name, data)` (traces and tests).

    Reads pass straight through, `drain` too when the inner stream has one (ptys), so deterministic delivery is kept.
    """

    def __init__(self, inner: ByteStream, name: str, tap: Tap) -> None:
        self.inner = inner
        self.name = name
        self._tap = tap
        if hasattr(inner, "drain"):
            self.drain = inner.drain  # type: ignore[attr-defined]

    def write(self, data: bytes) -> int:
        n = self.inner.write(data)
        if data:
            self._tap(self.name, bytes(data))
        return n

    def read(self, size: int = -1) -> bytes:
        return self.inner.read(size)

    @property
    def in_waiting(self) -> int:
        return self.inner.in_waiting

    def close(self) -> None:
        self.inner.close()
