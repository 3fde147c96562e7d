"""Straight obstacle faces in one frame: a heading cue from an arena built of grid cells.

Every wall, gate and border face in a grid arena runs along one of two axes. The floor contacts of one face, put
in the robot's frame, lie on a line whose direction is the face's angle to the camera axis, so the robot's heading
is known modulo a quarter turn from a single frame, with no map at all. Heading is what the humanoid loses fastest
(4 degrees per turn step, 3 per walking step) and what a mapping error costs most, so the particle filter weighs
this cue next to the contacts (docs/perception.md, "faces").

Input: per column, the contact's forward distance (mm, 0 = no contact) and the column's tan(bearing) in Q14.
The column's plane at bearing b holds points (X, X tan b): a straight floor line stays straight.
1. Runs: consecutive contact columns whose ranges do not jump (a jump is another obstacle or an occlusion edge).
2. Corners: a run is split once, at the point farthest from its chord, if that point is off the chord by more
   than `corner_mm`; both halves are fitted (a cell's corner shows two faces).
3. Fit: integer second moments; direction = atan2(2 Sxy, Sxx - Syy) / 2; the perpendicular scatter (smallest
   eigenvalue) against the length along the face (largest) gives the fit's own angular sd.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phone_app.fixedpoint import atan2_bau, isqrt

BAU_PER_RAD_Q0 = 10430  # 65536 / (2 pi)


@dataclass(frozen=True)
class Face:
    angle_bau: int  # direction of the face line in the robot frame, 0..32767 (a line has no sense)
    sd_bau: int  # angular sd of the fit (bau), floored at FaceParams.min_sd_bau
    points: int
    length_mm: int
    range_mm: int  # mean forward distance of the face's points
    lateral_mm: int = 0  # mean sideways offset of the face's points (left +): with range_mm, the face's centroid


@dataclass(frozen=True)
class FaceParams:
    min_points: int = 12  # columns on one face
    min_length_mm: int = 150
    max_range_mm: int = 1600  # contacts farther than this are too coarse (one row is > 4 cm there)
    jump_mm: int = 60  # a range step larger than this (+ range/16) between neighbouring columns ends a run
    corner_mm: int = 25  # split a run at its farthest point from the chord if farther than this (+ range/64)
    max_rms_mm: int = 20  # a fitted face whose perpendicular scatter is larger is not a straight face
    min_sd_bau: int = 364  # 2 degrees: row quantisation and sway are correlated along a face


def _runs(forward: np.ndarray, p: FaceParams) -> list[tuple[int, int]]:
    """Maximal column runs of usable contacts, split where the range jumps (all columns at once)."""
    ok = (forward > 0) & (forward <= p.max_range_mm)
    a, b = forward[:-1], forward[1:]
    jump = ok[:-1] & ok[1:] & (np.abs(a - b) > p.jump_mm + (np.maximum(a, b) >> 4))
    before = np.concatenate(([False], ok[:-1] & ~jump))  # column c continues the run of column c - 1
    after = np.concatenate((ok[1:] & ~jump, [False]))  # column c's run goes on at column c + 1
    starts = np.nonzero(ok & ~before)[0]
    ends = np.nonzero(ok & ~after)[0] + 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _split_at_corner(x: np.ndarray, y: np.ndarray, p: FaceParams) -> list[tuple[int, int]]:
    n = x.shape[0]
    dx, dy = int(x[-1] - x[0]), int(y[-1] - y[0])
    chord = isqrt(dx * dx + dy * dy)
    if chord == 0 or n < 2 * p.min_points:
        return [(0, n)]
    off = np.abs((x - x[0]) * dy - (y - y[0]) * dx) // chord  # mm from the chord
    k = int(np.argmax(off))
    if int(off[k]) <= p.corner_mm + (int(x[k]) >> 6):
        return [(0, n)]
    return [(0, k + 1), (k, n)]


def _fit(x: np.ndarray, y: np.ndarray, p: FaceParams) -> Face | None:
    n = int(x.shape[0])
    if n < p.min_points:
        return None
    mx, my = int(x.sum()) // n, int(y.sum()) // n
    dx, dy = x - mx, y - my
    sxx, syy, sxy = int((dx * dx).sum()), int((dy * dy).sum()), int((dx * dy).sum())
    disc = isqrt((sxx - syy) * (sxx - syy) + 4 * sxy * sxy)
    lam_max = (sxx + syy + disc) >> 1
    lam_min = max(0, (sxx + syy - disc) >> 1)
    length = 2 * isqrt(3 * lam_max // n)  # uniform spread: length = sqrt(12 var)
    if length < p.min_length_mm:
        return None
    rms = isqrt(lam_min // n)
    if rms > p.max_rms_mm:
        return None
    angle = (int(atan2_bau(2 * sxy, sxx - syy)) >> 1) & 0x7FFF
    # slope sd of a least-squares line: sqrt(lam_min / ((n - 2) lam_max)) radians
    sd_q16 = isqrt((lam_min << 32) // max(1, (n - 2) * lam_max))
    sd = max(p.min_sd_bau, (sd_q16 * BAU_PER_RAD_Q0) >> 16)
    return Face(angle, sd, n, length, mx, my)


def find_faces(forward_mm: np.ndarray, tan_q14: np.ndarray, params: FaceParams | None = None) -> list[Face]:
    """Faces from one class's per-column contacts: forward_mm (int, 0 = none) and the columns' tan(bearing) Q14."""
    p = params or FaceParams()
    forward_mm = np.asarray(forward_mm, dtype=np.int64)
    faces = []
    for a, b in _runs(forward_mm, p):
        if b - a < p.min_points:
            continue
        x = forward_mm[a:b]
        y = (x * tan_q14[a:b]) >> 14
        for s, e in _split_at_corner(x, y, p):
            face = _fit(x[s:e], y[s:e], p)
            if face is not None:
                faces.append(face)
    return faces


def quarter_turn_residual(angle_bau):
    """Signed distance (bau) from an angle to the nearest multiple of a quarter turn, in [-8192, 8191]."""
    return ((np.asarray(angle_bau, dtype=np.int64) + 8192) & 0x3FFF) - 8192
