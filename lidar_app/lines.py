"""Line segments from one LiDAR sweep by seeded region growing: the dissertation's Algorithms 2 and 3 (after Gao
et al. 2018).

A seed is `S_num` consecutive points that a line fits well: every point lies within ε of the fitted line, and
within δ of where its own ray meets that line (the "predicted point"), which rejects points that fit the line but
belong to something the ray reached first or last. The seed then grows forwards and backwards one point at a time
while the next point stays within ε of the line refitted to the points taken so far. A grown segment is kept when
it spans at least `L_min` and `P_min` points. Lines are fitted orthogonally (total least squares) because an
ordinary least-squares fit measures vertical offsets only and is poor on near-vertical walls.

Three things the pseudocode leaves open, settled here as Gao et al. describe them:
- the seed flag is reset for every candidate i (as printed, one failure would end the search);
- growing refits the line to the points accepted so far, [P_b + 1, P_f], and tests the next point against that
  refitted line (as printed, `fit_line(P_b, P_f)` would include the untested point P_b);
- after a segment, seed detection resumes at the point after it; after a seed that does not grow into a
  segment, at the next point.

Representation: Hesse normal form x·cos α + y·sin α = r with r >= 0 (in the frame of the points, normally the
robot frame), plus the two endpoints: the first and last points of the segment projected onto the line.

Beyond the dissertation (off by default): `max_gap_m` stops growing across a gap between consecutive points
wider than this, so collinear faces of two separate obstacles are not one segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Parameters. The dissertation names them but prints no values; these are chosen for a 25 cm grid arena, a 0.5 %
# range-noise LiDAR at 1 degree resolution and ranges up to 3 m (docs/lidar.md).
EPSILON_M = 0.02      # ε, m: largest distance from a point to the fitted line
DELTA_M = 0.05        # δ, m: largest distance from a point to its predicted point (its ray meets the line there)
S_NUM = 6             # S_num, points in a seed segment
P_MIN = 10            # P_min, fewest points in a line segment
L_MIN_M = 0.20        # L_min, m: shortest line segment (endpoint to endpoint)
MAX_GAP_M = None      # m or None: beyond the dissertation, largest gap between consecutive points in a segment


@dataclass(frozen=True)
class SrgParams:
    epsilon_m: float = EPSILON_M
    delta_m: float = DELTA_M
    s_num: int = S_NUM
    p_min: int = P_MIN
    l_min_m: float = L_MIN_M
    max_gap_m: float | None = MAX_GAP_M


@dataclass(frozen=True)
class Line:
    """x·cos(alpha) + y·sin(alpha) = r, r >= 0, with its endpoints and the point indices it was fitted to."""

    r: float
    alpha: float
    p0: tuple[float, float]
    p1: tuple[float, float]
    first: int   # index of the first point (in the input order)
    last: int    # index of the last point, inclusive

    @property
    def n_points(self) -> int:
        return self.last - self.first + 1

    @property
    def length(self) -> float:
        return math.hypot(self.p1[0] - self.p0[0], self.p1[1] - self.p0[1])


def fit_line(points: np.ndarray) -> tuple[float, float]:
    """Orthogonal (total least squares) fit: the (r, alpha) minimising the sum of squared perpendicular
    distances. The normal is the direction of least spread about the centroid."""
    mean = points.mean(axis=0)
    d = points - mean
    sxx, syy, sxy = float(d[:, 0] @ d[:, 0]), float(d[:, 1] @ d[:, 1]), float(d[:, 0] @ d[:, 1])
    alpha = 0.5 * math.atan2(-2.0 * sxy, syy - sxx)
    r = mean[0] * math.cos(alpha) + mean[1] * math.sin(alpha)
    if r < 0:
        r, alpha = -r, alpha + math.pi
    return r, (alpha + math.pi) % (2.0 * math.pi) - math.pi


def point_line_distance(points: np.ndarray, r: float, alpha: float) -> np.ndarray:
    return np.abs(points[:, 0] * math.cos(alpha) + points[:, 1] * math.sin(alpha) - r)


def predicted_points(points: np.ndarray, r: float, alpha: float) -> np.ndarray:
    """Where each point's own ray (from the origin through the point) meets the line; NaN when parallel."""
    bearing = np.arctan2(points[:, 1], points[:, 0])
    denom = np.cos(bearing - alpha)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(np.abs(denom) > 1e-9, r / denom, np.nan)
    rho = np.where(rho > 0, rho, np.nan)  # the line lies behind the sensor along this ray
    return np.column_stack((rho * np.cos(bearing), rho * np.sin(bearing)))


def seed_segment_detection(points: np.ndarray, start: int, params: SrgParams) -> tuple[int, int] | None:
    """Algorithm 2 from index `start`: the first window [i, j], j = i + S_num - 1, whose fitted line passes both
    tests for every point in it."""
    n = len(points)
    for i in range(start, n - params.p_min + 1):
        j = i + params.s_num - 1
        if j >= n:
            break
        window = points[i:j + 1]
        if params.max_gap_m is not None and np.any(np.hypot(*np.diff(window, axis=0).T) > params.max_gap_m):
            continue
        r, alpha = fit_line(window)
        predicted = predicted_points(window, r, alpha)
        d1 = np.hypot(*(window - predicted).T)
        if not np.all(d1 <= params.delta_m):  # NaN (ray parallel to the line) fails too
            continue
        if np.all(point_line_distance(window, r, alpha) <= params.epsilon_m):
            return i, j
    return None


def seed_segment_growing(points: np.ndarray, seed: tuple[int, int], params: SrgParams, floor: int = 0) -> Line | None:
    """Algorithm 3: grow the seed forwards then backwards while the next point is within ε of the line refitted
    to the points taken so far; keep it if it is at least L_min long with at least P_min points. Growing
    backwards stops at `floor`, the first point not already in an earlier segment."""
    n = len(points)
    i, j = seed
    pb, pf = i, j
    r, alpha = fit_line(points[pb:pf + 1])

    def close(k: int, prev: int) -> bool:
        if params.max_gap_m is not None and math.dist(points[k], points[prev]) > params.max_gap_m:
            return False
        return float(point_line_distance(points[k:k + 1], r, alpha)[0]) < params.epsilon_m

    while pf + 1 < n and close(pf + 1, pf):
        pf += 1
        r, alpha = fit_line(points[pb:pf + 1])
    while pb - 1 >= floor and close(pb - 1, pb):
        pb -= 1
        r, alpha = fit_line(points[pb:pf + 1])
    p0, p1 = project(points[pb], r, alpha), project(points[pf], r, alpha)
    length = math.dist(p0, p1)
    if length >= params.l_min_m and (pf - pb + 1) >= params.p_min:
        return Line(r, alpha, p0, p1, pb, pf)
    return None


def project(point: np.ndarray, r: float, alpha: float) -> tuple[float, float]:
    """The foot of the perpendicular from `point` onto the line."""
    c, s = math.cos(alpha), math.sin(alpha)
    d = float(point[0]) * c + float(point[1]) * s - r
    return (float(point[0]) - d * c, float(point[1]) - d * s)


def extract_lines(points: np.ndarray, params: SrgParams = SrgParams()) -> list[Line]:
    """Every segment in one sweep's points (in ray order, out-of-range rays already dropped)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    lines: list[Line] = []
    start = 0
    while start <= len(pts) - params.p_min:
        seed = seed_segment_detection(pts, start, params)
        if seed is None:
            break
        line = seed_segment_growing(pts, seed, params, floor=start)
        if line is None:
            start = seed[0] + 1
        else:
            lines.append(line)
            start = line.last + 1
    return lines
