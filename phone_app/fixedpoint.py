"""Fixed-point arithmetic for the phone's hot paths: binary angles, table trigonometry, integer sqrt, integer RNG.

The Nokia 5500's ARM9 has no FPU, so the paper kept its filter and map integer-only. Everything here works on
Python ints and numpy integer arrays. Tables are built once at import with floats (start-up cost, not hot path);
the functions that use them never touch a float.

Units: angles in binary angle units (bau), 65536 per turn, so wrap-around is a mask; lengths in millimetres;
trigonometric values in Q14 (16384 = 1.0).
"""

from __future__ import annotations

import math

import numpy as np

BAU_PER_TURN = 65536
BAU_MASK = BAU_PER_TURN - 1
HALF_TURN = BAU_PER_TURN >> 1
QUARTER_TURN = BAU_PER_TURN >> 2
Q14 = 1 << 14

# 4096-entry sine table (16 bau per entry, 0.088 deg): 8 KB of int16 on the phone, error < 2e-3.
SIN_TABLE_BITS = 12
SIN_TABLE_SIZE = 1 << SIN_TABLE_BITS
_SIN_SHIFT = 16 - SIN_TABLE_BITS
SIN_Q14 = np.round(np.sin(np.arange(SIN_TABLE_SIZE) * (2 * math.pi / SIN_TABLE_SIZE)) * Q14).astype(np.int32)

# atan(k / 1024) for k = 0..1024 in bau: the first octant; atan2 reduces every input to it.
ATAN_TABLE_BITS = 10
ATAN_TABLE_SIZE = 1 << ATAN_TABLE_BITS
ATAN_BAU = np.round(np.arctan(np.arange(ATAN_TABLE_SIZE + 1) / ATAN_TABLE_SIZE) * (BAU_PER_TURN / (2 * math.pi)))
ATAN_BAU = ATAN_BAU.astype(np.int32)
_ATAN_LIST = [int(v) for v in ATAN_BAU]  # the same table as Python ints, for the scalar path

_ROUND_SHIFT = 1 << (_SIN_SHIFT - 1)


def bau_from_rad(rad: float) -> int:
    """Start-up/boundary conversion (world radians -> phone bau); not for hot paths."""
    return int(round(rad * BAU_PER_TURN / (2 * math.pi))) & BAU_MASK


def bau_of_degrees(deg: int) -> int:
    """Whole degrees -> bau, in integers (floor), for parameters given in degrees on the phone."""
    return deg * BAU_PER_TURN // 360


def bau_from_deg(deg: float) -> int:
    """Start-up/boundary conversion (degrees -> bau), e.g. for noise parameters."""
    return int(round(deg * BAU_PER_TURN / 360.0))


def rad_from_bau(bau: int) -> float:
    """Boundary conversion for metrics and plots; a signed result in (-pi, pi]."""
    return wrap_bau_signed(int(bau)) * (2 * math.pi / BAU_PER_TURN)


def wrap_bau(a):
    """Wrap into 0..65535 (works on ints and int arrays)."""
    return a & BAU_MASK


def wrap_bau_signed(a):
    """Wrap into -32768..32767: the signed angle difference."""
    return ((a + 32768) & BAU_MASK) - 32768


def sin_q14(a):
    """sin of a binary angle in Q14, by table with rounding to the nearest entry."""
    idx = ((a + _ROUND_SHIFT) >> _SIN_SHIFT) & (SIN_TABLE_SIZE - 1)
    return SIN_Q14[idx] if isinstance(idx, np.ndarray) else int(SIN_Q14[idx])


def cos_q14(a):
    """cos of a binary angle in Q14 (sin shifted by a quarter turn)."""
    return sin_q14(a + (BAU_PER_TURN >> 2))


def atan2_bau(y, x):
    """Binary angle of the vector (x, y), 0..65535; (0, 0) gives 0.

    Octant reduction plus one table lookup of atan(min/max): error below 0.1 deg, enough for bearings and means.
    Works elementwise on int arrays; two ints take a plain-integer path (numpy on one value costs far more).
    """
    if type(y) is int and type(x) is int:
        return _atan2_bau_int(y, x)
    y_arr = np.asarray(y, dtype=np.int64)
    x_arr = np.asarray(x, dtype=np.int64)
    ay = np.abs(y_arr)
    ax = np.abs(x_arr)
    big = np.maximum(ax, ay)
    small = np.minimum(ax, ay)
    safe_big = np.where(big == 0, 1, big)
    ratio = (small * ATAN_TABLE_SIZE + (safe_big >> 1)) // safe_big
    ang = ATAN_BAU[ratio].astype(np.int64)
    ang = np.where(ay > ax, (BAU_PER_TURN >> 2) - ang, ang)  # second octant
    ang = np.where(x_arr < 0, (BAU_PER_TURN >> 1) - ang, ang)  # left half-plane
    ang = np.where(y_arr < 0, BAU_PER_TURN - ang, ang)  # lower half-plane
    ang = ang & BAU_MASK
    if ang.ndim == 0:
        return int(ang)
    return ang


def _atan2_bau_int(y: int, x: int) -> int:
    if x == 0 and y == 0:
        return 0
    ax, ay = abs(x), abs(y)
    if ax >= ay:
        a = _ATAN_LIST[(ay * ATAN_TABLE_SIZE + (ax >> 1)) // ax]
    else:
        a = QUARTER_TURN - _ATAN_LIST[(ax * ATAN_TABLE_SIZE + (ay >> 1)) // ay]
    if x < 0:
        a = HALF_TURN - a
    if y < 0:
        a = -a
    return a & BAU_MASK


def isqrt_array(v) -> np.ndarray:
    """Floor integer square root of non-negative int64 values, bit by bit (what a divide-less core would do).

    Plain Python integers, one value at a time: the callers pass one to a hundred values, where a 32-step loop of
    numpy calls costs far more than the arithmetic. The loop starts at the highest power of four not above the
    value (the higher trial bits can never be taken), so the result is the same as the full 32-step loop's.
    """
    a = np.asarray(v, dtype=np.int64)
    out = []
    for n in a.ravel().tolist():
        if n < 0:
            raise ValueError("isqrt_array: negative input")
        result = 0
        bit = 1 << ((n.bit_length() - 1) & ~1) if n else 0
        while bit:
            trial = result + bit
            if n >= trial:
                n -= trial
                result = (result >> 1) + bit
            else:
                result >>= 1
            bit >>= 2
        out.append(result)
    return np.array(out, dtype=np.int64).reshape(a.shape)


def isqrt(v: int) -> int:
    """Scalar floor integer square root."""
    if v < 0:
        raise ValueError("isqrt: negative input")
    return math.isqrt(int(v))


def mul_q14(a, q):
    """a * q / 2^14 rounded, with q in Q14 (ints or int arrays)."""
    return (a * q + (Q14 >> 1)) >> 14


def polar_to_xy_mm(range_mm, bearing_bau):
    """(range, angle) -> (dx, dy) in mm through the Q14 tables."""
    return mul_q14(range_mm, cos_q14(bearing_bau)), mul_q14(range_mm, sin_q14(bearing_bau))


_MASK64 = (1 << 64) - 1


def _splitmix64(state: int) -> tuple[int, int]:
    state = (state + 0x9E3779B97F4A7C15) & _MASK64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return state, z ^ (z >> 31)


class IntRng:
    """Seeded xorshift64 generator with `lanes` independent streams advanced together (one numpy op per draw).

    Why lanes: the filter draws one number per particle per step; stepping 100 streams at once keeps the Python
    overhead small while staying bit-exact and reproducible from the seed. Lanes are seeded by splitmix64.
    """

    def __init__(self, seed: int, lanes: int = 128) -> None:
        if lanes < 1:
            raise ValueError(f"IntRng: lanes must be >= 1, got {lanes}")
        s = int(seed) & _MASK64
        states = []
        for _ in range(lanes):
            s, z = _splitmix64(s)
            states.append(z or 0x2545F4914F6CDD1D)
        self._state = np.array(states, dtype=np.uint64)
        self.lanes = lanes
        self.draws = 0  # number of 32-bit values produced (the cycle model charges per draw)

    def _step(self) -> np.ndarray:
        s = self._state
        s ^= s << np.uint64(13)
        s ^= s >> np.uint64(7)
        s ^= s << np.uint64(17)
        self._state = s
        return (s >> np.uint64(32)).astype(np.int64)

    def u32(self, n: int) -> np.ndarray:
        """n uniform integers in 0..2^32-1 (int64 array)."""
        if n <= 0:
            return np.zeros(0, dtype=np.int64)
        chunks = []
        remaining = n
        while remaining > 0:
            out = self._step()
            chunks.append(out[:remaining])
            remaining -= len(chunks[-1])
        self.draws += n
        return np.concatenate(chunks) if len(chunks) > 1 else chunks[0]

    def below(self, n: int, bound: int) -> np.ndarray:
        """n integers uniform in 0..bound-1 (multiply-shift, no division)."""
        if bound <= 0:
            raise ValueError(f"IntRng.below: bound must be > 0, got {bound}")
        return (self.u32(n) * int(bound)) >> 32

    def normal(self, n: int, sigma: int) -> np.ndarray:
        """n integers ~ N(0, sigma^2): Irwin-Hall sum of 4 uniforms (tails cut at +-3.46 sigma).

        A sum of four 12-bit uniforms has sd 2364.9 (= 4096 * sqrt(1/3)); the scale uses the Q12 constant
        1732 = 4096 / 2364.9 * 1000, so no division by a float is needed.
        """
        if sigma == 0:
            return np.zeros(n, dtype=np.int64)
        raw_a = self.u32(n)
        raw_b = self.u32(n)
        s = (raw_a & 0xFFF) + ((raw_a >> 16) & 0xFFF) + (raw_b & 0xFFF) + ((raw_b >> 16) & 0xFFF)
        centred = s * 2 - 16380  # 2 * (sum - 8190): keeps the half-unit exact
        return (centred * int(sigma) * 1732 + 4096000) // 8192000
