"""An occupancy grid from LiDAR scans and the EKF pose, at the arena's cell resolution (section 2.3.1's grid map).

Each cell holds the log-odds that it is occupied. Per scan, every cell gets one vote: `L_OCC` when at least as
many rays ended in it as passed through it, `L_FREE` when rays only (or mostly) passed through. A wall face lies
on a cell edge, so a return is counted `HIT_PUSH_M` beyond the measured range, into the obstacle; a noisy return
that falls short lands in the free cell in front, where the many rays passing through outvote it; free votes
stop `FREE_MARGIN_M` short of the return, so a long one cannot vote its own wall free. A ray with no return
clears its whole length. Returns that land outside the arena are the border, which is not a map cell.

`scoreable()` turns the grid into what world.score.score_map reads for the humanoids' recency grids: a uint8
array where > 0 means an obstacle was seen (here 1..255 growing with the evidence), 0 free or unknown.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

L_OCC = 0.9            # log-odds added by a return in a cell
L_FREE = -0.4          # log-odds added by a ray passing through a cell
L_MIN, L_MAX = -4.0, 6.0  # clamps, so a cell can change its mind after a few scans
OCC_LOGODDS = 0.5      # occupied above this (probability 0.62)
FREE_LOGODDS = -0.5    # free below this
HIT_PUSH_M = 0.01      # m: how far past the measured range the hit is counted
FREE_MARGIN_M = 0.10   # m: free votes stop this short of a return (a long noisy return on a grazing ray would
                       # otherwise put the last free sample inside the wall it hit)
SAMPLE_FRAC = 0.3      # of a cell: step of the free-space samples along a ray


@njit(cache=True)
def _integrate(logodds, seen, x0, y0, c, s, r, max_range_m, step, n, cell_m):
    """One scan's votes, in place: per cell the free-space samples of every ray (samples past a ray's free length,
    its range less FREE_MARGIN_M, repeat its end point) and the returns counted HIT_PUSH_M beyond the range,
    points outside the arena dropped; then each cell's one vote and the clamp. Compiled (numba): one loop instead
    of (rays x samples) arrays and a dozen array passes, with the same arithmetic."""
    rows, cols = logodds.shape
    samples = np.zeros((rows, cols), np.int64)
    hits = np.zeros((rows, cols), np.int64)
    width, height = cols * cell_m, rows * cell_m
    push = HIT_PUSH_M
    free_len = np.empty(r.shape[0])
    hit = np.empty(r.shape[0], np.bool_)
    for i in range(r.shape[0]):
        hit[i] = np.isfinite(r[i])
        free_len[i] = max((r[i] if hit[i] else max_range_m) - FREE_MARGIN_M, 0.0)
    for i in range(c.shape[0]):
        for k in range(n):
            t = k * step
            last = t >= free_len[i]
            if last:
                t = free_len[i]  # this sample and every later one are the ray's end point
            x, y = x0 + t * c[i], y0 + t * s[i]
            if x >= 0 and y >= 0 and x < width and y < height:
                samples[rows - 1 - int(math.floor(y / cell_m)), int(math.floor(x / cell_m))] += (n - k) if last else 1
            if last:
                break
        if hit[i]:
            d = r[i] + push
            x, y = x0 + d * c[i], y0 + d * s[i]
            if x >= 0 and y >= 0 and x < width and y < height:
                hits[rows - 1 - int(math.floor(y / cell_m)), int(math.floor(x / cell_m))] += 1
    for row in range(rows):
        for col in range(cols):
            # samples per cell, in rays: a ray crossing a cell leaves about 1 / SAMPLE_FRAC samples in it
            passes = samples[row, col] * SAMPLE_FRAC
            occ = hits[row, col] > 0 and hits[row, col] >= passes
            free = passes > 0 and not occ
            if free:
                logodds[row, col] += L_FREE
            elif occ:
                logodds[row, col] += L_OCC
            logodds[row, col] = min(max(logodds[row, col], L_MIN), L_MAX)
            if free or occ:
                seen[row, col] = True


class OccupancyGrid:
    """Log-odds occupancy on the arena grid (row 0 north, like world.arena)."""

    def __init__(self, rows: int, cols: int, cell_m: float) -> None:
        self.rows, self.cols, self.cell_m = int(rows), int(cols), float(cell_m)
        self.logodds = np.zeros((self.rows, self.cols))
        self.seen = np.zeros((self.rows, self.cols), dtype=bool)
        self.scans = 0

    def _cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        inside = (x >= 0) & (y >= 0) & (x < self.cols * self.cell_m) & (y < self.rows * self.cell_m)
        col = np.floor(x / self.cell_m).astype(np.intp)
        row = self.rows - 1 - np.floor(y / self.cell_m).astype(np.intp)
        return row[inside], col[inside], inside

    def integrate(self, pose: tuple[float, float, float], angles: np.ndarray, ranges: np.ndarray,
                  max_range_m: float) -> None:
        """Add one scan taken at `pose` (world frame; ranges inf = no return within max_range_m)."""
        x0, y0, th = (float(v) for v in pose)
        a = np.asarray(angles, float) + th
        r = np.asarray(ranges, float)
        step = SAMPLE_FRAC * self.cell_m
        n = int(math.ceil(max_range_m / step)) + 1
        _integrate(self.logodds, self.seen, x0, y0, np.cos(a), np.sin(a), r, max_range_m, step, n, self.cell_m)
        self.scans += 1

    def occupied(self) -> np.ndarray:
        return self.logodds > OCC_LOGODDS

    def free(self) -> np.ndarray:
        return self.seen & (self.logodds < FREE_LOGODDS)

    def scoreable(self) -> np.ndarray:
        """uint8, > 0 where an obstacle was seen (the value grows with the evidence), for world.score."""
        level = np.clip(np.round(self.logodds / L_MAX * 255.0), 1, 255)
        return np.where(self.occupied(), level, 0).astype(np.uint8)
