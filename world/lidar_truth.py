"""Ground truth for the LiDAR robots' line features: the arena's straight obstacle faces, and matching against them.

Line extraction (lidar_app.lines) is scored here, on the world side, because only the world knows where the walls
really are. A true wall is a maximal straight run of cell edges with an obstacle on one side and free space on
the other (the border counts as an obstacle); its normal points into the free side.

Matching follows the issue's tolerance: an extracted segment (in the world frame) is correct when some true wall
has the same orientation within `angle_tol_rad`, the same offset within `offset_tol_m`, and overlaps the
segment's extent. A true wall counts as visible from a pose when at least `min_points` noise-free rays hit it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from world.arena import GATE, WALL, Arena


@dataclass(frozen=True)
class TrueWall:
    """x·cos(alpha) + y·sin(alpha) = r (world frame, alpha is the normal into free space), from s0 to s1 along
    the direction (-sin alpha, cos alpha)."""

    r: float
    alpha: float
    s0: float
    s1: float


def true_walls(arena: Arena, gates_block: bool = True) -> list[TrueWall]:
    occ = arena.grid == WALL
    if gates_block:
        occ = occ | (arena.grid == GATE)
    up = np.ones((arena.rows + 2, arena.cols + 2), dtype=bool)  # [iy + 1, ix + 1], iy north-growing
    up[1:-1, 1:-1] = np.flipud(occ)
    h = arena.cell_m
    walls: list[TrueWall] = []
    # vertical faces at x = ix * h between cells ix-1 and ix (padded indices ix, ix+1)
    for ix in range(arena.cols + 1):
        for normal_east in (True, False):
            left, right = up[1:-1, ix], up[1:-1, ix + 1]  # cell west of the line, cell east of it
            face = (left & ~right) if normal_east else (right & ~left)
            for a, b in _runs(face):
                alpha = 0.0 if normal_east else math.pi
                r = ix * h if normal_east else -ix * h
                s0, s1 = (a * h, b * h) if normal_east else (-b * h, -a * h)
                walls.append(TrueWall(r, alpha, s0, s1))
    for iy in range(arena.rows + 1):
        for normal_north in (True, False):
            below, above = up[iy, 1:-1], up[iy + 1, 1:-1]
            face = (below & ~above) if normal_north else (above & ~below)
            for a, b in _runs(face):
                alpha = math.pi / 2 if normal_north else -math.pi / 2
                r = iy * h if normal_north else -iy * h
                s0, s1 = (-b * h, -a * h) if normal_north else (a * h, b * h)
                walls.append(TrueWall(r, alpha, s0, s1))
    return walls


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index runs of True."""
    out, start = [], None
    for i, v in enumerate(list(mask) + [False]):
        if v and start is None:
            start = i
        elif not v and start is not None:
            out.append((start, i))
            start = None
    return out


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def matches(wall: TrueWall, p0: tuple[float, float], p1: tuple[float, float], angle_tol_rad: float,
            offset_tol_m: float) -> bool:
    """Does the world-frame segment p0-p1 lie along `wall` (either normal sign) and overlap it?"""
    seg_dir = math.atan2(p1[1] - p0[1], p1[0] - p0[0])
    seg_normal = seg_dir + math.pi / 2
    diff = _wrap(seg_normal - wall.alpha)
    if min(abs(diff), abs(abs(diff) - math.pi)) > angle_tol_rad:
        return False
    c, s = math.cos(wall.alpha), math.sin(wall.alpha)
    mid = ((p0[0] + p1[0]) / 2, (p0[1] + p1[1]) / 2)
    if abs(mid[0] * c + mid[1] * s - wall.r) > offset_tol_m:
        return False
    # the fitted line's offset (not just the midpoint's): both endpoints near the wall line
    if max(abs(p[0] * c + p[1] * s - wall.r) for p in (p0, p1)) > offset_tol_m + 0.5 * math.dist(p0, p1) * \
            math.sin(angle_tol_rad):
        return False
    t0, t1 = sorted(-p[0] * s + p[1] * c for p in (p0, p1))
    return t1 > wall.s0 and t0 < wall.s1


def visible_walls(arena: Arena, walls: list[TrueWall], pose: tuple[float, float, float], ranges: np.ndarray,
                  angles: np.ndarray, min_points: int) -> list[int]:
    """Indices of the walls hit by at least `min_points` of the noise-free rays `ranges` from `pose`."""
    ok = np.isfinite(ranges)
    a = angles[ok] + pose[2]
    px, py = pose[0] + ranges[ok] * np.cos(a), pose[1] + ranges[ok] * np.sin(a)
    out = []
    for i, w in enumerate(walls):
        c, s = math.cos(w.alpha), math.sin(w.alpha)
        on = np.abs(px * c + py * s - w.r) < 1e-6
        t = -px * s + py * c
        # facing the right way: the sensor is on the free side of the face
        front = pose[0] * c + pose[1] * s - w.r > 0
        n = int(np.count_nonzero(on & (t > w.s0 + 1e-9) & (t < w.s1 - 1e-9)))
        if front and n >= min_points:
            out.append(i)
    return out


def score_segments(walls: list[TrueWall], visible: list[int], segments: list[tuple[tuple[float, float],
                   tuple[float, float]]], angle_tol_rad: float = math.radians(2.0),
                   offset_tol_m: float = 0.02) -> tuple[int, int, int, int]:
    """(correct segments, all segments, visible walls found, visible walls) for precision and recall."""
    correct = sum(1 for p0, p1 in segments if any(matches(w, p0, p1, angle_tol_rad, offset_tol_m) for w in walls))
    found = sum(1 for i in visible if any(matches(walls[i], p0, p1, angle_tol_rad, offset_tol_m)
                                          for p0, p1 in segments))
    return correct, len(segments), found, len(visible)


def chi2_bounds(dof: int, z: float = 1.959964) -> tuple[float, float]:
    """Two-sided 95 % bounds of a χ²(dof) variable, Wilson-Hilferty approximation."""
    a = 2.0 / (9.0 * dof)
    return dof * (1 - a - z * math.sqrt(a)) ** 3, dof * (1 - a + z * math.sqrt(a)) ** 3


Segment = tuple[tuple[float, float], tuple[float, float]]


def observe_segments(segments: list[Segment], pose: tuple[float, float, float], rng: np.random.Generator,
                     sigma_r: float, sigma_phi: float, max_range: float = 2.0, two_sided: bool = True) -> list[tuple]:
    """Synthetic line observations for filter tests, without a scan: each segment ((x0, y0), (x1, y1)) whose line
    is 0.3 m to `max_range` from the robot, as (r, phi, p0, p1) in the robot frame (r >= 0; the fields of
    lidar_app.ekf_slam.Observation) with Gaussian noise on (r, phi), and the endpoints of the part within
    `max_range` projected onto the noisy line. `two_sided` False: a segment is seen only from its right-hand
    side (walking from its first point to its second), so a closed polygon listed clockwise faces inwards."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    out = []
    for a, b in segments:
        pr = [np.array([(p[0] - x) * c + (p[1] - y) * s, -(p[0] - x) * s + (p[1] - y) * c]) for p in (a, b)]
        d = pr[1] - pr[0]
        alpha = math.atan2(d[1], d[0]) + math.pi / 2
        r = float(pr[0] @ [math.cos(alpha), math.sin(alpha)])
        if r < 0:
            if not two_sided:
                continue
            r, alpha = -r, alpha + math.pi
        if not 0.3 <= r <= max_range:
            continue
        # the part of the segment within max_range of the robot
        u = d / np.linalg.norm(d)
        t0, t1 = -float(pr[0] @ u), float(np.linalg.norm(d))
        half = math.sqrt(max_range ** 2 - r * r)
        lo, hi = max(0.0, t0 - half), min(t1, t0 + half)
        if hi - lo < 0.3:
            continue
        ends = [pr[0] + lo * u, pr[0] + hi * u]
        rn, an = r + rng.normal(0, sigma_r), _wrap(alpha + rng.normal(0, sigma_phi))
        n = np.array([math.cos(an), math.sin(an)])
        ends = [tuple(p - (p @ n - rn) * n) for p in ends]
        out.append((rn, an, ends[0], ends[1]))
    return out
