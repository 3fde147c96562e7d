"""Seeded faults on the infrared wire: bit errors, error bursts, dropped bytes, and the beam being cut.

An infrared link fails in a few typical ways: single bit errors at the edge of range, bursts when sunlight or a
fluorescent lamp swamps the receiver, lost bytes when the UART overruns, and a complete cut when a robot turns
away. `FaultyStream` wraps one end of any ByteStream and applies these to the bytes that end *writes*, so wrapping
both ends of a pair corrupts both directions independently. `WireFaults` is the shared control (cut and restore
act on both directions at once). Everything comes from one `numpy.random.Generator`: the same seed and the same
writes give the same faults.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bridge.stream import ByteStream, StreamWrapper


@dataclass
class FaultCounters:
    bytes_in: int = 0  # bytes offered to the wire
    bytes_out: int = 0  # bytes that reached the peer (possibly corrupted)
    bits_flipped: int = 0
    bursts: int = 0
    burst_bytes: int = 0  # bytes replaced by garbage inside bursts
    bytes_dropped: int = 0  # single bytes lost (receiver overrun)
    bytes_cut: int = 0  # bytes lost while the link was cut


@dataclass
class WireFaults:
    """Fault settings and the cut switch, shared by the streams of one wire.

    `ber`: probability that each bit is inverted. `burst_rate`: probability that a burst starts at a byte;
    a burst replaces `burst_len` (min, max) bytes with random ones. `drop_rate`: probability a byte is lost.
    """

    seed: int = 0
    ber: float = 0.0
    burst_rate: float = 0.0
    burst_len: tuple[int, int] = (2, 16)
    drop_rate: float = 0.0
    cut_active: bool = False
    counters: FaultCounters = field(default_factory=FaultCounters)
    _streams: int = 0

    def __post_init__(self) -> None:
        for name in ("ber", "burst_rate", "drop_rate"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
        lo, hi = self.burst_len
        if not 1 <= lo <= hi:
            raise ValueError(f"burst_len must be (min, max) with 1 <= min <= max, got {self.burst_len}")

    def cut(self) -> None:
        """Block the beam: from now on every byte written in either direction is lost."""
        self.cut_active = True

    def restore(self) -> None:
        self.cut_active = False

    def wrap(self, inner: ByteStream) -> FaultyStream:
        """A faulty view of `inner`; each wrapped end draws from its own generator (seed, stream index)."""
        rng = np.random.default_rng([self.seed, self._streams])
        self._streams += 1
        return FaultyStream(inner, self, rng)

    def corrupt(self, data: bytes, rng: np.random.Generator) -> bytes:
        c = self.counters
        c.bytes_in += len(data)
        if self.cut_active:
            c.bytes_cut += len(data)
            return b""
        buf = bytearray(data)
        n = len(buf)
        if n and self.ber > 0.0:
            flips = int(rng.binomial(8 * n, self.ber))
            for pos in rng.integers(0, 8 * n, size=flips):
                buf[int(pos) >> 3] ^= 1 << (int(pos) & 7)
            c.bits_flipped += flips
        if n and self.burst_rate > 0.0:
            starts = np.flatnonzero(rng.random(n) < self.burst_rate)
            for start in starts:
                length = int(rng.integers(self.burst_len[0], self.burst_len[1] + 1))
                end = min(n, int(start) + length)
                buf[int(start) : end] = rng.integers(0, 256, size=end - int(start), dtype=np.uint8).tobytes()
                c.bursts += 1
                c.burst_bytes += end - int(start)
        if n and self.drop_rate > 0.0:
            keep = rng.random(n) >= self.drop_rate
            c.bytes_dropped += int(n - keep.sum())
            buf = bytearray(np.frombuffer(bytes(buf), dtype=np.uint8)[keep].tobytes())
        c.bytes_out += len(buf)
        return bytes(buf)


class FaultyStream(StreamWrapper):
    """A ByteStream whose writes pass through `WireFaults`; reads (and a pty's `drain`) go straight through."""

    def __init__(self, inner: ByteStream, faults: WireFaults, rng: np.random.Generator) -> None:
        super().__init__(inner)
        self.faults = faults
        self._rng = rng

    def _write(self, data: bytes) -> int:
        out = self.faults.corrupt(data, self._rng)
        if out:
            self.inner.write(out)
        return len(data)

    def drain(self) -> bytes:  # an inner stream with its own drain replaces this (StreamWrapper)
        return self.inner.read()
