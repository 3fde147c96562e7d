"""The paper's recency occupancy grid (section 5.2): one byte per 25 cm cell, > 0 means "a landmark is here".

Rules, exactly as the paper states them, with the free choices as documented parameters:
- the camera sees an object whose cell (relative to the pose estimate) already holds a landmark: recency +=
  `increment` (default 4; the paper only says "incremented"); otherwise the cell is set to `new_value` (128);
- the camera sees nothing along a view ray of length l (the maximum sensor range, or shorter when a robot or the
  border blocks it): every landmark whose circle of radius `circle_radius_mm` (default 100 mm, inside the cell) the
  ray segment crosses is decremented by `decrement` (default 4);
- values saturate at 0 and 255; a landmark decremented to 0 is gone.
- detections beyond `max_range_mm` (default 1500 mm) are not mapped: a 0.7 deg pitch sway is a 6 % range error
  there, enough to land a contact in the wrong cell (they still count for the filter and free rays keep 2 m).
- `clear_before_hits` (off = the paper) also treats the ray up to each detection, less a margin, as empty.
Step sizes 4/4 and the 1.5 m mapping range were chosen on arena1-3 with the true pose (docs/perception.md).
Where the detection lands: vision reports the ground contact on the obstacle's near face. By default
(`depth_offset_mm=None`) the point is snapped to the cell edge line it is fewest mm of ray travel away from (a
range error moves it along the ray) and the cell on the far side of that edge (in the ray's direction) gets the
landmark: pushing along an oblique ray instead would slide points near a
corner into the neighbouring cell. A number pushes the point that far along the ray instead.

`seen` marks cells swept by any view ray (for frontier exploration). Integer-only: positions in mm, angles in bau,
Q14 trigonometry; the ray/circle test uses exact integer arithmetic; ray traversal samples every quarter cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phone_app import budget
from phone_app.fixedpoint import cos_q14, sin_q14
from phone_app.ranges import MAX_SENSOR_RANGE_MM

FREE, WALL, GATE = 0, 1, 2
_CLASS_CODE = {"wall": WALL, "gate": GATE}


@dataclass(frozen=True)
class RecencyParams:
    new_value: int = 128
    increment: int = 4
    decrement: int = 4
    circle_radius_mm: int | None = None  # None = 2/5 of a cell (100 mm at 25 cm)
    depth_offset_mm: int | None = None  # None = snap to the face (see module docstring)
    max_range_mm: int | None = MAX_SENSOR_RANGE_MM  # ignore detections beyond this (None = all the vision reports)
    clear_before_hits: bool = False  # extension: the ray up to a detection (less a margin) is an empty ray too
    clear_margin_mm: int = 80  # ... ending clear_margin_mm + range/16 before the contact
    # How many of one frame's empty rays may each take `decrement` off the same landmark (0 = all of them, the
    # paper's per-ray reading). A frame casts a ray per few image columns, so at 1 m four or five cross one
    # landmark circle: one frame with the pose a little off, or one blurred frame that missed the wall, erased a
    # landmark however often it had been seen.
    max_crossings_per_frame: int = 0


class RecencyMap:
    def __init__(self, rows: int, cols: int, cell_mm: int = 250, params: RecencyParams | None = None) -> None:
        if rows <= 0 or cols <= 0 or cell_mm <= 0:
            raise ValueError(f"RecencyMap: rows, cols and cell_mm must be > 0, got {rows}, {cols}, {cell_mm}")
        self.rows, self.cols, self.cell_mm = int(rows), int(cols), int(cell_mm)
        self.params = params or RecencyParams()
        p = self.params
        if not (1 <= p.new_value <= 255 and 0 <= p.increment <= 255 and 0 <= p.decrement <= 255
                and p.max_crossings_per_frame >= 0):
            raise ValueError(f"RecencyMap: bad parameters {p}")
        self.radius_mm = self.cell_mm * 2 // 5 if p.circle_radius_mm is None else int(p.circle_radius_mm)
        self.depth_mm = None if p.depth_offset_mm is None else int(p.depth_offset_mm)
        self.grid = np.zeros((self.rows, self.cols), dtype=np.uint8)
        self.kind = np.zeros((self.rows, self.cols), dtype=np.uint8)  # WALL or GATE where grid > 0
        self.seen = np.zeros((self.rows, self.cols), dtype=np.uint8)
        self.cost = budget.DEFAULT_COST
        self.last_cycles = 0

    # -- geometry (integer) -------------------------------------------------------------------------------------
    def cell_of_mm(self, x_mm, y_mm):
        """(row, col) arrays of points; row 0 = north. Points outside give out-of-range indices."""
        col = x_mm // self.cell_mm
        row = (self.rows - 1) - (y_mm // self.cell_mm)
        return row, col

    def _inside(self, row, col):
        return (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)

    def face_cell(self, ex, ey, dir_x, dir_y):
        """Cell behind the face a contact point lies on: snap to the nearest grid line, step into the far side."""
        cell = self.cell_mm
        half = cell >> 1
        fx = ex % cell
        fy = ey % cell
        dist_x = np.minimum(fx, cell - fx)  # to the nearest vertical edge line
        dist_y = np.minimum(fy, cell - fy)
        line_x = ((ex + half) // cell) * cell
        line_y = ((ey + half) // cell) * cell
        # the line the point is fewer ray-travel mm from (range error moves the point along the ray)
        vertical = (dist_x * np.abs(dir_y) <= dist_y * np.abs(dir_x)) & (dir_x != 0) | (dir_y == 0)
        px = np.where(vertical, line_x + np.where(dir_x > 0, half, -half), ex)
        py = np.where(vertical, ey, line_y + np.where(dir_y > 0, half, -half))
        return self.cell_of_mm(px, py)

    def cell_centre_mm(self, row, col):
        half = self.cell_mm >> 1
        return col * self.cell_mm + half, (self.rows - 1 - row) * self.cell_mm + half

    def _mark_seen(self, x0: int, y0: int, ang, length) -> int:
        """Mark cells along rays from (x0, y0); returns the number of samples (for the cycle count)."""
        ang = np.asarray(ang, dtype=np.int64)
        length = np.asarray(length, dtype=np.int64)
        if ang.size == 0:
            return 0
        step = max(1, self.cell_mm >> 2)
        n = int(length.max()) // step + 1
        k = np.arange(n + 1, dtype=np.int64)[None, :] * step  # (1, n+1)
        dist = np.minimum(k, length[:, None])
        xs = x0 + ((dist * cos_q14(ang)[:, None]) >> 14)
        ys = y0 + ((dist * sin_q14(ang)[:, None]) >> 14)
        valid = k <= length[:, None] + step - 1
        r, c = self.cell_of_mm(xs, ys)
        ok = valid & self._inside(r, c)
        self.seen[r[ok], c[ok]] = 1
        return int(valid.sum())

    # -- the paper's rules --------------------------------------------------------------------------------------
    def observe(self, pose, result) -> int:
        """Apply one frame's detections and free rays seen from `pose` (x_mm, y_mm, theta_bau). Returns cycles."""
        x0, y0, th = (int(v) for v in pose)
        p = self.params
        ray_samples = 0
        circle_tests = 0
        marks = [d for d in result.detections if d.cls in _CLASS_CODE
                 and (p.max_range_mm is None or d.range_mm <= p.max_range_mm)]
        if marks:
            ang = np.array([th + d.bearing_bau for d in marks], dtype=np.int64)
            rng = np.array([d.range_mm for d in marks], dtype=np.int64)
            if self.depth_mm is not None:
                rng = rng + self.depth_mm
            ex = x0 + ((rng * cos_q14(ang)) >> 14)
            ey = y0 + ((rng * sin_q14(ang)) >> 14)
            if self.depth_mm is None:
                rows, cols = self.face_cell(ex, ey, cos_q14(ang), sin_q14(ang))
            else:
                rows, cols = self.cell_of_mm(ex, ey)
            codes = [_CLASS_CODE[d.cls] for d in marks]
            for r, c, code in zip(rows.tolist(), cols.tolist(), codes, strict=True):
                if not (0 <= r < self.rows and 0 <= c < self.cols):
                    continue
                v = int(self.grid[r, c])
                self.grid[r, c] = min(255, v + p.increment) if v > 0 else p.new_value
                self.kind[r, c] = code
            ray_samples += self._mark_seen(x0, y0, ang, rng)
        empty = list(result.free_rays)
        if p.clear_before_hits:
            for d in result.detections:
                if d.cls in _CLASS_CODE:
                    empty.append((d.bearing_bau, d.range_mm - p.clear_margin_mm - (d.range_mm >> 4)))
        if empty:
            ang = np.array([th + b for b, _ in empty], dtype=np.int64)
            length = np.array([max(0, int(ln)) for _, ln in empty], dtype=np.int64)
            lr, lc = np.nonzero(self.grid)
            if lr.size:
                cx, cy = self.cell_centre_mm(lr.astype(np.int64), lc.astype(np.int64))
                dx = (length * cos_q14(ang)) >> 14  # (R,)
                dy = (length * sin_q14(ang)) >> 14
                hits = segment_hits_circles(x0, y0, dx, dy, cx, cy, self.radius_mm)  # (R, L) bool
                circle_tests += int(hits.size)
                crossings = hits.sum(axis=0).astype(np.int64)
                if p.max_crossings_per_frame > 0:
                    crossings = np.minimum(crossings, p.max_crossings_per_frame)
                count = crossings * p.decrement
                newv = np.maximum(0, self.grid[lr, lc].astype(np.int64) - count)
                self.grid[lr, lc] = newv.astype(np.uint8)
                self.kind[lr[newv == 0], lc[newv == 0]] = FREE
            ray_samples += self._mark_seen(x0, y0, ang, length)
        self.last_cycles = self.cost.map_observe(len(marks), ray_samples, circle_tests)
        return self.last_cycles

    def merge_cell(self, r: int, c: int, value: int, kind: int = WALL) -> None:
        """Team rule (section 5.3): a landmark here keeps the larger recency, otherwise the received one."""
        r, c, value = int(r), int(c), int(value)
        if not (0 <= r < self.rows and 0 <= c < self.cols):
            raise ValueError(f"merge_cell: cell ({r}, {c}) outside the {self.rows}x{self.cols} map")
        if not 0 <= value <= 255:
            raise ValueError(f"merge_cell: recency {value} outside 0..255")
        if value == 0:
            return
        old = int(self.grid[r, c])
        self.grid[r, c] = max(old, value) if old > 0 else value
        if old == 0 or value >= old:
            self.kind[r, c] = kind if kind in (WALL, GATE) else WALL
        self.seen[r, c] = 1

    def occupied(self) -> np.ndarray:
        return self.grid > 0

    def landmarks(self) -> list[tuple[int, int, int, int]]:
        """(row, col, recency, kind) of every landmark: what a team message carries."""
        rr, cc = np.nonzero(self.grid)
        return [(int(r), int(c), int(self.grid[r, c]), int(self.kind[r, c])) for r, c in zip(rr, cc, strict=True)]


def segment_hits_circles(x0: int, y0: int, dx, dy, cx, cy, radius: int) -> np.ndarray:
    """Exact integer test: does segment (x0,y0)->(x0+dx,y0+dy) come within `radius` of centre (cx,cy)?

    dx, dy: (R,) segments; cx, cy: (L,) centres -> (R, L) bool. Squared distances in int64 (mm^2 up to ~1e8,
    products up to ~1e16: safe).
    """
    dx = np.asarray(dx, dtype=np.int64)[:, None]
    dy = np.asarray(dy, dtype=np.int64)[:, None]
    wx = np.asarray(cx, dtype=np.int64)[None, :] - x0
    wy = np.asarray(cy, dtype=np.int64)[None, :] - y0
    dd = dx * dx + dy * dy
    t = wx * dx + wy * dy
    ww = wx * wx + wy * wy
    ex, ey = wx - dx, wy - dy
    end2 = ex * ex + ey * ey
    safe_dd = np.where(dd == 0, 1, dd)
    mid2 = ww - (t * t) // safe_dd
    dist2 = np.where(t <= 0, ww, np.where(t >= dd, end2, mid2))
    return dist2 <= radius * radius
