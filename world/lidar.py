"""A 360° LiDAR in the arena: the dissertation's Algorithm 1, vectorised.

The dissertation casts `num_rays` rays and walks each one outwards a unit at a time up to `max_distance` until it
meets an object, which costs O(d·r). Here every ray is traced exactly through the arena's cells at once (a
grid traversal: the ray can only change cell where it crosses a grid line, so only those crossings are tested),
which is both exact and fast enough to scan every control tick. `scan_stepping` keeps the dissertation's
stepping loop as the reference the benchmark and the tests compare against.

Conventions:
- ray i points at `i * 2π / num_rays` radians from the robot's heading (counter-clockwise), as in Algorithm 1;
- ranges are metres from the sensor (the dissertation returned `j / max_distance`; metres are easier to check);
- a ray that meets nothing within `max_range_m` returns `inf` (`Scan.valid` is False there); noise is never
  added to such a ray, and a noisy hit is never turned into a miss or clipped;
- the arena border is an obstacle (robots cannot cross it); walls always are, gates are when `gates_block`
  (a LiDAR mounted lower than the gate's top bar sees it as a wall);
- Gaussian range noise has standard deviation `range_noise_frac * range + range_noise_m`;
- angle quantisation: the ray really leaves at its nominal angle plus `angle_jitter_rad` Gaussian jitter, but is
  reported at its nominal (quantised) angle, as an encoder with `num_rays` steps would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from world.arena import GATE, WALL, Arena

# Defaults. The dissertation names num_rays and max_distance but gives no values; these suit a 16 x 16 arena of
# 25 cm cells (a ray reaches about half way across it, about twice the humanoid camera's 1.5 m).
NUM_RAYS = 360              # rays per scan (one per degree)
MAX_RANGE_M = 3.0           # m
RANGE_NOISE_FRAC = 0.005    # range noise sigma as a fraction of the range (0.5 %)
RANGE_NOISE_M = 0.0         # m, range noise sigma added to the fractional part
ANGLE_JITTER_RAD = 0.0      # rad, sigma of the true ray direction around its reported angle
STEP_M = 0.01               # m, the stepping loop's step (Algorithm 1 steps one pixel; one pixel = 1 cm here)


@dataclass(frozen=True)
class LidarConfig:
    num_rays: int = NUM_RAYS
    max_range_m: float = MAX_RANGE_M
    range_noise_frac: float = RANGE_NOISE_FRAC
    range_noise_m: float = RANGE_NOISE_M
    angle_jitter_rad: float = ANGLE_JITTER_RAD
    gates_block: bool = True

    def __post_init__(self) -> None:
        if self.num_rays < 1:
            raise ValueError(f"num_rays must be >= 1, got {self.num_rays}")
        if not self.max_range_m > 0:
            raise ValueError(f"max_range_m must be > 0, got {self.max_range_m}")
        if self.range_noise_frac < 0 or self.range_noise_m < 0 or self.angle_jitter_rad < 0:
            raise ValueError("noise levels must be >= 0")


NOISELESS = LidarConfig(range_noise_frac=0.0, range_noise_m=0.0, angle_jitter_rad=0.0)


@dataclass(frozen=True)
class Scan:
    """One sweep. `angles` are relative to the robot's heading; `ranges` are metres, inf where nothing was hit."""

    angles: np.ndarray  # (N,) float64, rad
    ranges: np.ndarray  # (N,) float64, m; inf = no return within max_range_m
    max_range_m: float

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.ranges)

    def points(self) -> np.ndarray:
        """(M, 2) hit points in the robot frame (x forward, y left), in ray order, out-of-range rays dropped."""
        ok = self.valid
        r, a = self.ranges[ok], self.angles[ok]
        return np.column_stack((r * np.cos(a), r * np.sin(a)))


def obstacle_grid(arena: Arena, gates_block: bool = True, pad: int = 1) -> np.ndarray:
    """The arena as the LiDAR sees it, flipped so row index grows northwards and padded with a `pad`-cell ring
    of obstacles (the border): index [iy + pad, ix + pad] is the cell whose south-west corner is (ix, iy) cells
    from the origin. A ring as wide as the range lets `cast_rays` index without bounds checks."""
    occupied = arena.grid == WALL
    if gates_block:
        occupied = occupied | (arena.grid == GATE)
    padded = np.ones((arena.rows + 2 * pad, arena.cols + 2 * pad), dtype=bool)
    padded[pad:pad + arena.rows, pad:pad + arena.cols] = np.flipud(occupied)
    return padded


def ring_for(cell_m: float, max_range_m: float) -> int:
    """Border ring width (cells) that keeps every crossing `cast_rays` tests inside the padded grid."""
    return int(math.ceil(max_range_m / cell_m)) + 4


def cast_rays(padded: np.ndarray, pad: int, cell_m: float, x: float, y: float, directions: np.ndarray,
              max_range_m: float) -> np.ndarray:
    """Exact distance (m) along each direction (rad, world frame) to the first obstacle cell, inf beyond range.

    A ray can only enter a new cell where it crosses a grid line, so only the crossings of the vertical and of the
    horizontal grid lines within range are tested, and the first crossing whose entered cell is an obstacle is the
    hit: an exact grid traversal (`_first_crossings`, compiled), not the dissertation's fixed steps.
    `padded` comes from `obstacle_grid` with `pad >= ring_for(cell_m, max_range_m)`."""
    u, w = x / cell_m + pad, y / cell_m + pad  # position in cells, in the padded grid
    ix0, iy0 = math.floor(u), math.floor(w)
    rows, cols = padded.shape
    if not (0 <= iy0 < rows and 0 <= ix0 < cols) or padded[iy0, ix0]:
        return np.zeros(len(directions))  # the sensor is inside an obstacle: everything touches it
    n = int(math.ceil(max_range_m / cell_m)) + 1
    best = _first_crossings(padded, np.cos(directions), np.sin(directions), ix0, iy0, u, w, n)
    best *= cell_m
    best[best > max_range_m] = np.inf
    return best


@njit(cache=True)
def _first_crossings(padded, c, s_, ix0, iy0, u, w, n):
    """The first obstacle crossing of each ray, in cells (inf when none within n crossings per axis). Compiled
    (numba): a loop per ray that stops at its first hit does a tenth of the work of the whole (rays x crossings)
    arrays, with the same arithmetic, so the same distances. `c`, `s_` come from numpy's cos and sin."""
    rows, cols = padded.shape
    t_cap = n + 1.0  # beyond the range; keeps the indices of near-parallel rays inside the ring
    best = np.full(c.shape[0], np.inf)
    for i in range(c.shape[0]):
        for axis in range(2):
            if axis == 0:
                along, across, i0, origin, other = c[i], s_[i], ix0, u, w
            else:
                along, across, i0, origin, other = s_[i], c[i], iy0, w, u
            # Crossings of the grid lines perpendicular to `along`: the ray enters cell i0 + sign*(k+1) at
            # parameter t_k = t_0 + k / |along| (in cells), and is at `other + t_k * across` on the other axis.
            pos = 1 if along >= 0 else 0
            sign = 1.0 if along >= 0 else -1.0
            mag = max(abs(along), 1e-12)
            t0 = (i0 + pos - origin) * sign / mag
            for k in range(n):
                t = min(t0 + k / mag, t_cap)
                if t >= best[i]:
                    break
                cell_along = int(i0 + sign * (k + 1.0))
                cell_across = int(other + t * across)
                hit = padded[cell_across, cell_along] if axis == 0 else padded[cell_along, cell_across]
                if hit:
                    best[i] = t
                    break
    return best


class Lidar:
    """A LiDAR bound to one arena; `scan` is called with the sensor's true pose and the caller's random stream."""

    def __init__(self, arena: Arena, config: LidarConfig = LidarConfig()) -> None:
        self.arena = arena
        self.config = config
        self._pad = ring_for(arena.cell_m, config.max_range_m)
        self._padded = obstacle_grid(arena, config.gates_block, self._pad)
        self.angles = np.arange(config.num_rays) * (2.0 * math.pi / config.num_rays)

    def true_ranges(self, pose: tuple[float, float, float], angles: np.ndarray | None = None) -> np.ndarray:
        """Noise-free ranges along `angles` (relative to the heading; default: the nominal rays)."""
        a = self.angles if angles is None else np.asarray(angles, float)
        return cast_rays(self._padded, self._pad, self.arena.cell_m, float(pose[0]), float(pose[1]), a + float(pose[2]),
                         self.config.max_range_m)

    def scan(self, pose: tuple[float, float, float], rng: np.random.Generator | None) -> Scan:
        """One sweep from `pose`. With `rng` None the scan is noise-free whatever the config says."""
        cfg = self.config
        directions = self.angles
        if rng is not None and cfg.angle_jitter_rad > 0:
            directions = directions + rng.normal(0.0, cfg.angle_jitter_rad, directions.shape)
        ranges = self.true_ranges(pose, directions)
        if rng is not None and (cfg.range_noise_frac > 0 or cfg.range_noise_m > 0):
            hit = np.isfinite(ranges)
            sigma = cfg.range_noise_frac * np.where(hit, ranges, 0.0) + cfg.range_noise_m
            noise = rng.normal(0.0, 1.0, ranges.shape) * sigma
            ranges = np.where(hit, np.maximum(ranges + noise, 0.0), np.inf)
        return Scan(self.angles.copy(), ranges, cfg.max_range_m)


def is_object(arena: Arena, x: float, y: float, gates_block: bool = True) -> bool:
    """Algorithm 1's `environment.is_object`: outside the arena (the border) or in a wall (or gate) cell."""
    cell = arena.cell_of(x, y)
    if cell is None:
        return True
    kind = int(arena.grid[cell])
    return kind == WALL or (gates_block and kind == GATE)


def scan_stepping(arena: Arena, pose: tuple[float, float, float], num_rays: int = NUM_RAYS,
                  max_range_m: float = MAX_RANGE_M, step_m: float = STEP_M, gates_block: bool = True) -> np.ndarray:
    """The dissertation's Algorithm 1 as written: for each ray, step j = 0, 1, ... up to max_distance and stop at
    the first object. O(d·r) Python steps; kept as the reference for the vectorised scan (within one step)."""
    x0, y0, theta = float(pose[0]), float(pose[1]), float(pose[2])
    steps = int(max_range_m / step_m)
    out = np.full(num_rays, np.inf)
    for i in range(num_rays):
        angle = theta + i * 2.0 * math.pi / num_rays
        c, s = math.cos(angle), math.sin(angle)
        for j in range(steps + 1):
            d = j * step_m
            if is_object(arena, x0 + d * c, y0 + d * s, gates_block):
                out[i] = d
                break
    return out
