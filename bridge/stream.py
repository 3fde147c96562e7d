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

from bridge.errors import LinkError

Tap = Callable[[str, bytes], None]  # (direction "a->b" / "b->a", data)


@runtime_checkable
class ByteStream(Protocol):
    def write(self, data: bytes) -> int: ...

    def read(self, size: int = -1) -> bytes: ...

    @property
    def in_waiting(self) -> int: ...

    def close(self) -> None: ...


class StreamClosedError(LinkError, OSError):
    """Raised by a write to a stream whose peer or self has been closed."""


class StreamBase:
    """The shared work of every concrete stream, so a transport writes only `_write`, `_read` and `_close`.

    As in python-can's bus base: the public methods keep the byte counters that deterministic delivery relies on
    (`bytes_written` / `bytes_read`, read by a peer's `drain`), show writes to an optional tap, refuse writes after
    close, and make `close()` idempotent and a context manager; the hooks only move bytes.
    """

    def __init__(self, name: str, tap: Tap | None = None) -> None:
        self.name = name
        self.closed = False
        self.bytes_written = 0
        self.bytes_read = 0
        self._tap = tap

    def write(self, data: bytes) -> int:
        if self.closed:
            raise StreamClosedError(f"write on closed stream {self.name}")
        data = bytes(data)
        if not data:
            return 0
        sent = self._write(data)
        self.bytes_written += sent
        if self._tap is not None:
            self._tap(self.name, data)
        return sent

    def read(self, size: int = -1, timeout: float = 0.0) -> bytes:
        """Up to `size` bytes (all when -1) that are there now, waiting at most `timeout` s for the first."""
        out = self._read(size, timeout)
        self.bytes_read += len(out)
        return out

    @property
    def in_waiting(self) -> int:
        return self._in_waiting()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._close()

    def __enter__(self) -> StreamBase:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- hooks
    def _write(self, data: bytes) -> int:
        raise NotImplementedError

    def _read(self, size: int, timeout: float) -> bytes:
        raise NotImplementedError

    def _in_waiting(self) -> int:
        raise NotImplementedError

    def _close(self) -> None:
        pass


class StreamWrapper(StreamBase):
    """A stream that adds behaviour on the way out (a tap, wire pacing) around another; reads pass straight through,
    and so does `drain` when the inner stream has one (ptys), so deterministic delivery is kept."""

    def __init__(self, inner: ByteStream, name: str | None = None, tap: Tap | None = None) -> None:
        super().__init__(name or getattr(inner, "name", type(inner).__name__), tap)
        self.inner = inner
        if hasattr(inner, "drain"):
            self.drain = inner.drain  # type: ignore[attr-defined]

    def _write(self, data: bytes) -> int:
        return self.inner.write(data)

    def _read(self, size: int, timeout: float) -> bytes:
        return self.inner.read(size)

    def _in_waiting(self) -> int:
        return self.inner.in_waiting

    def _close(self) -> None:
        self.inner.close()


class _Buffer:
    def __init__(self) -> None:
        self.chunks: deque[bytes] = deque()
        self.size = 0
        self.lock = threading.Lock()
        self.ready = threading.Condition(self.lock)
        self.waiting = 0  # readers blocked in `ready.wait` (a write notifies only when there is one)


class MemoryStream(StreamBase):
    """One end of an in-memory byte pipe; made in pairs by `memory_pair`."""

    def __init__(self, inbox: _Buffer, outbox: _Buffer, name: str, tap: Tap | None) -> None:
        super().__init__(name, tap)
        self._inbox = inbox
        self._outbox = outbox
        self.peer: MemoryStream | None = None

    def write(self, data: bytes) -> int:
        if self.peer is not None and self.peer.closed:
            raise StreamClosedError(f"write on stream {self.name} whose peer is closed")
        return super().write(data)

    def read(self, size: int = -1, timeout: float = 0.0) -> bytes:
        """`StreamBase.read`, with nothing there and no wait answered before the call to `_read` (an IrDA end
        reads its wire every tick, and most ticks nothing has arrived): b"", and no bytes to count."""
        if not self._inbox.size and timeout <= 0:
            return b""
        out = self._read(size, timeout)
        self.bytes_read += len(out)
        return out

    def _write(self, data: bytes) -> int:
        with self._outbox.ready:
            self._outbox.chunks.append(data)
            self._outbox.size += len(data)
            if self._outbox.waiting:
                self._outbox.ready.notify_all()
        return len(data)

    def _read(self, size: int, timeout: float) -> bytes:
        if not self._inbox.size and timeout <= 0:
            return b""  # nothing there and no wait: what the locked path gives, without the lock (read every tick)
        with self._inbox.ready:
            if not self._inbox.size and timeout > 0:
                self._inbox.waiting += 1
                try:
                    self._inbox.ready.wait(timeout)
                finally:
                    self._inbox.waiting -= 1
            chunks = self._inbox.chunks
            if size < 0 and len(chunks) == 1:  # one chunk waiting, all of it wanted: it is the answer
                out = chunks.popleft()
                self._inbox.size -= len(out)
                return out
            out = bytearray()
            while self._inbox.chunks and (size < 0 or len(out) < size):
                chunk = self._inbox.chunks.popleft()
                take = len(chunk) if size < 0 else min(len(chunk), size - len(out))
                out += chunk[:take]
                if take < len(chunk):
                    self._inbox.chunks.appendleft(chunk[take:])
            self._inbox.size -= len(out)
        return bytes(out)

    def _in_waiting(self) -> int:
        return self._inbox.size


def memory_pair(name_a: str = "a", name_b: str = "b", tap: Tap | None = None) -> tuple[MemoryStream, MemoryStream]:
    """Two connected in-memory streams; `tap(direction, data)` sees every write (for traces and tests)."""
    a_to_b, b_to_a = _Buffer(), _Buffer()
    a = MemoryStream(b_to_a, a_to_b, f"{name_a}->{name_b}", tap)
    b = MemoryStream(a_to_b, b_to_a, f"{name_b}->{name_a}", tap)
    a.peer, b.peer = b, a
    return a, b


class TapStream(StreamWrapper):
    """Wraps any ByteStream and shows every byte written through it to `tap(name, data)` (traces and tests)."""

    def __init__(self, inner: ByteStream, name: str, tap: Tap) -> None:
        super().__init__(inner, name, tap)
