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

from lidar_app import srg_kernel

# Parameters. The dissertation names them but prints no values; these are chosen for a 25 cm grid arena, a 0.5 %
# range-noise LiDAR at 1 degree resolution and ranges up to 3 m (docs/lidar.md). P_min and L_min are set so a
# single 25 cm cell face is not a line: such short fits pick up the corner points of the next face and are biased
# by a degree or more, the same way scan after scan, which the EKF cannot average out (measured: docs/lidar.md).
EPSILON_M = 0.02      # ε, m: largest distance from a point to the fitted line
DELTA_M = 0.05        # δ, m: largest distance from a point to its predicted point (its ray meets the line there)
S_NUM = 6             # S_num, points in a seed segment
P_MIN = 15            # P_min, fewest points in a line segment
L_MIN_M = 0.30        # L_min, m: shortest line segment (endpoint to endpoint)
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


class _Sums:
    """Running sums of a point set, so growing a segment refits in O(1) per point (same fit as `fit_line`)."""

    __slots__ = ("n", "sx", "sy", "sxx", "syy", "sxy")

    def __init__(self) -> None:
        self.n, self.sx, self.sy, self.sxx, self.syy, self.sxy = 0, 0.0, 0.0, 0.0, 0.0, 0.0

    def add(self, x: float, y: float) -> None:
        self.n += 1
        self.sx += x
        self.sy += y
        self.sxx += x * x
        self.syy += y * y
        self.sxy += x * y

    def fit(self) -> tuple[float, float, float, float]:
        """(r, alpha, cos alpha, sin alpha) of the orthogonal fit."""
        n = self.n
        mx, my = self.sx / n, self.sy / n
        cxx, cyy, cxy = self.sxx - n * mx * mx, self.syy - n * my * my, self.sxy - n * mx * my
        alpha = 0.5 * math.atan2(-2.0 * cxy, cyy - cxx)
        c, s = math.cos(alpha), math.sin(alpha)
        r = mx * c + my * s
        if r < 0:
            r, alpha, c, s = -r, alpha + math.pi, -c, -s
        return r, (alpha + math.pi) % (2.0 * math.pi) - math.pi, c, s


def _seed_ok(xs: list[float], ys: list[float], i: int, j: int, params: SrgParams) -> bool:
    """Algorithm 2's two tests for every point of the window [i, j]."""
    sums = _Sums()
    for k in range(i, j + 1):
        sums.add(xs[k], ys[k])
    r, _, c, s = sums.fit()
    for k in range(i, j + 1):
        x, y = xs[k], ys[k]
        # predicted point: where the ray through (x, y) meets the line
        cos_incidence = (x * c + y * s) / math.hypot(x, y) if (x or y) else 0.0
        if cos_incidence <= 1e-9 or r <= 0:
            return False
        rho = r / cos_incidence
        norm = math.hypot(x, y)
        if abs(norm - rho) > params.delta_m:  # |point - predicted point|, both on the same ray
            return False
        if abs(x * c + y * s - r) > params.epsilon_m:
            return False
    return True


def seed_segment_detection(points: np.ndarray, start: int, params: SrgParams,
                           _xy: tuple[list[float], list[float]] | None = None) -> tuple[int, int] | None:
    """Algorithm 2 from index `start`: the first window [i, j], j = i + S_num - 1, whose fitted line passes both
    tests for every point in it."""
    xs, ys = _xy if _xy is not None else (points[:, 0].tolist(), points[:, 1].tolist())
    n = len(xs)
    for i in range(start, n - params.p_min + 1):
        j = i + params.s_num - 1
        if j >= n:
            break
        if params.max_gap_m is not None and any(math.hypot(xs[k + 1] - xs[k], ys[k + 1] - ys[k]) > params.max_gap_m
                                                for k in range(i, j)):
            continue
        if _seed_ok(xs, ys, i, j, params):
            return i, j
    return None


def seed_segment_growing(points: np.ndarray, seed: tuple[int, int], params: SrgParams, floor: int = 0,
                         _xy: tuple[list[float], list[float]] | None = None) -> Line | None:
    """Algorithm 3: grow the seed forwards then backwards while the next point is within ε of the line refitted
    to the points taken so far; keep it if it is at least L_min long with at least P_min points. Growing
    backwards stops at `floor`, the first point not already in an earlier segment."""
    xs, ys = _xy if _xy is not None else (points[:, 0].tolist(), points[:, 1].tolist())
    n = len(xs)
    i, j = seed
    pb, pf = i, j
    sums = _Sums()
    for k in range(pb, pf + 1):
        sums.add(xs[k], ys[k])
    r, alpha, c, s = sums.fit()
    gap = params.max_gap_m

    def close(k: int, prev: int) -> bool:
        if gap is not None and math.hypot(xs[k] - xs[prev], ys[k] - ys[prev]) > gap:
            return False
        return abs(xs[k] * c + ys[k] * s - r) < params.epsilon_m

    while pf + 1 < n and close(pf + 1, pf):
        pf += 1
        sums.add(xs[pf], ys[pf])
        r, alpha, c, s = sums.fit()
    while pb - 1 >= floor and close(pb - 1, pb):
        pb -= 1
        sums.add(xs[pb], ys[pb])
        r, alpha, c, s = sums.fit()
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
    """Every segment in one sweep's points (in ray order, out-of-range rays already dropped): the compiled
    kernel (`lidar_app.srg_kernel`), which returns what `extract_lines_reference` returns."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) < params.p_min:
        return []
    xs, ys = np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])
    gap = srg_kernel.NO_GAP if params.max_gap_m is None else float(params.max_gap_m)
    rows = srg_kernel.extract(xs, ys, float(params.epsilon_m), float(params.delta_m), int(params.s_num),
                              int(params.p_min), float(params.l_min_m), gap)
    return [Line(float(r), float(a), (float(x0), float(y0)), (float(x1), float(y1)), int(f), int(la))
            for r, a, x0, y0, x1, y1, f, la in rows.tolist()]


def extract_lines_reference(points: np.ndarray, params: SrgParams = SrgParams()) -> list[Line]:
    """Algorithms 2 and 3 in plain Python, step by step: the reference the compiled kernel is checked against."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    xy = (pts[:, 0].tolist(), pts[:, 1].tolist())
    lines: list[Line] = []
    start = 0
    while start <= len(pts) - params.p_min:
        seed = seed_segment_detection(pts, start, params, xy)
        if seed is None:
            break
        line = seed_segment_growing(pts, seed, params, floor=start, _xy=xy)
        if line is None:
            start = seed[0] + 1
        else:
            lines.append(line)
            start = line.last + 1
    return lines
