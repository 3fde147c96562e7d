"""LIS302DL-like 3-axis accelerometer of the Nokia 5500: what the phone app reads to tell stepping from standing.

Datasheet figures used: +-2 g full scale, 18 mg per digit typical sensitivity, 8-bit two's complement output
(so readings saturate at -128..127 digits, i.e. about +-2.3 g), 100 Hz output data rate. Noise ~1 mg rms/sqrt(Hz)
class, modelled as 0.5 digit sd per sample.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

MG_PER_DIGIT = 18
ODR_HZ = 100
SAMPLE_PERIOD_US = 1_000_000 // ODR_HZ
FULL_SCALE_G = 2.0
NOISE_AHEAD = 384  # standard normals drawn at once (128 samples)


class Accelerometer:
    """Quantises the body's acceleration (g, body frame) into 8-bit samples on a 100 Hz grid."""

    def __init__(self, rng: np.random.Generator, noise_digits: float = 0.5) -> None:
        self.rng = rng
        self.noise_digits = float(noise_digits)
        self._last_sample_us: int | None = None
        self._last: tuple[int, int, int] = (0, 0, 0)
        self._normals: list[float] = []  # standard normals drawn ahead, in the generator's order
        self._next = 0

    def quantise(self, accel_g: Sequence[float]) -> tuple[int, int, int]:
        """One sample (digits) of acceleration `accel_g` (ax, ay, az) in g."""
        # Plain floats, not numpy: on three values numpy's call overhead is most of the cost (this runs 100 times
        # per simulated second per robot). The arithmetic is the same IEEE double sequence as the array form
        # (a * 1000 / 18 + noise, round half to even, clip), and the noise is the same draw of three normals.
        if len(accel_g) != 3:
            raise ValueError(f"Accelerometer: need (ax, ay, az) in g, got {accel_g!r}")
        ax, ay, az = float(accel_g[0]), float(accel_g[1]), float(accel_g[2])
        if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
            raise ValueError(f"Accelerometer: acceleration must be finite, got {accel_g!r}")
        nx, ny, nz = self._noise()
        # `_digit` of each axis, written out (three calls fewer a sample): round half to even, then clip.
        qx, qy, qz = round(ax * 1000.0 / MG_PER_DIGIT + nx), round(ay * 1000.0 / MG_PER_DIGIT + ny), \
            round(az * 1000.0 / MG_PER_DIGIT + nz)
        return (-128 if qx < -128 else 127 if qx > 127 else qx, -128 if qy < -128 else 127 if qy > 127 else qy,
                -128 if qz < -128 else 127 if qz > 127 else qz)

    def _noise(self) -> tuple[float, float, float]:
        """Three draws of N(0, noise_digits²): what `rng.normal(0.0, noise_digits, 3)` gives, taken from standard
        normals drawn NOISE_AHEAD at a time (numpy's normal is loc + scale * the same standard normal, and one
        draw of n values is n draws in turn), so a sample costs no generator call."""
        i = self._next
        if i + 3 > len(self._normals):
            self._normals = self._normals[i:] + self.rng.standard_normal(NOISE_AHEAD).tolist()
            i = 0
        self._next = i + 3
        sd, z = self.noise_digits, self._normals
        return 0.0 + sd * z[i], 0.0 + sd * z[i + 1], 0.0 + sd * z[i + 2]

    sample = quantise  # for a caller that already ticks at 100 Hz (the same function: one call fewer a sample)

    def read(self, t_us: int, accel_g: Sequence[float]) -> tuple[int, int, int]:
        """The register value at time t_us: a new sample only when a 10 ms output period has passed."""
        if self._last_sample_us is None or t_us - self._last_sample_us >= SAMPLE_PERIOD_US:
            self._last = self.quantise(accel_g)
            self._last_sample_us = t_us - (t_us % SAMPLE_PERIOD_US)
        return self._last

    def samples(self, accel_series_g: Sequence[Sequence[float]]) -> np.ndarray:
        """Quantise a 100 Hz series of accelerations: (n, 3) int8 digits."""
        return np.array([self.quantise(a) for a in accel_series_g], dtype=np.int8).reshape(-1, 3)

