"""Baud-rate pacing in virtual time.

A pty delivers 10 KB "at 9600 baud" in under a millisecond, so an unpaced emulation would make the infrared link
look hundreds of times faster than it is. A `Pacer` holds written bytes and releases each one only when a real
asynchronous line (10 bits per byte: start, 8 data, stop) would have finished sending it; the line stays busy
between writes, so back-to-back frames queue behind each other. The baud rate can change between frames, which is
how IrLAP switches from the 9600-baud discovery speed to the negotiated one.
"""

from __future__ import annotations

from collections import deque

from bridge.uart import BITS_PER_BYTE, US_PER_S, wire_time_us


class Pacer:
    """Bytes in at `push(data, now_us)`, out at `release(now_us)` no faster than `baud` allows."""

    def __init__(self, baud: int = 9600) -> None:
        self.baud = baud
        self._queue: deque[tuple[int, int, bytes]] = deque()  # (start_us, baud, chunk)
        self._line_free_us = 0
        self.bytes_released = 0

    def set_baud(self, baud: int) -> None:
        if baud <= 0:
            raise ValueError(f"baud must be positive, got {baud}")
        self.baud = baud

    def push(self, data: bytes, now_us: int) -> None:
        if not data:
            return
        start = max(now_us, self._line_free_us)
        self._queue.append((start, self.baud, bytes(data)))
        self._line_free_us = start + self._duration_us(len(data), self.baud)

    def release(self, now_us: int) -> bytes:
        """Every byte whose last bit has left the transmitter by `now_us`."""
        out = bytearray()
        while self._queue:
            start, baud, chunk = self._queue[0]
            done = 0 if now_us <= start else (now_us - start) * baud // (BITS_PER_BYTE * US_PER_S)
            if done >= len(chunk):
                out += chunk
                self._queue.popleft()
                continue
            if done > 0:
                out += chunk[:done]
                advanced = start + self._duration_us(done, baud)
                self._queue[0] = (advanced, baud, chunk[done:])
            break
        self.bytes_released += len(out)
        return bytes(out)

    def clear(self) -> int:
        """Forget everything not yet sent (the line was cut); returns how many bytes were dropped."""
        dropped = self.queued
        self._queue.clear()
        return dropped

    def busy_until_us(self) -> int:
        """When the last queued byte will have been sent (the line is idle after this)."""
        return self._line_free_us

    @property
    def queued(self) -> int:
        return sum(len(c) for _, _, c in self._queue)

    @staticmethod
    def _duration_us(n_bytes: int, baud: int) -> int:
        return wire_time_us(n_bytes, baud)
