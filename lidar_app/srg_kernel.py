"""Seeded region growing compiled (numba): the same steps as `lidar_app.lines`, one call per sweep.

Why: in pure Python a sweep costs about 10 ms (every seed window is fitted point by point, and a seed that does
not grow into a segment is grown again from the next point), which alone held a LiDAR mission to about 6 x real
time; compiled, a sweep takes tens of microseconds. The readable reference is `lidar_app.lines` (its
`seed_segment_detection`, `seed_segment_growing` and `extract_lines_reference`); this kernel follows it operation
by operation, in the same floating-point order, and tests/lidar/test_srg_lines.py checks that the two return the
same segments on noisy scans of every built-in arena. `cache=True` keeps the compiled code in __pycache__, so only
the first run on a machine pays the compilation (a few seconds).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

NO_GAP = -1.0  # max_gap_m None, as a number the kernel can take
COLUMNS = 8    # r, alpha, p0x, p0y, p1x, p1y, first, last


@njit(cache=True)
def _fit(n, sx, sy, sxx, syy, sxy):
    mx, my = sx / n, sy / n
    cxx, cyy, cxy = sxx - n * mx * mx, syy - n * my * my, sxy - n * mx * my
    alpha = 0.5 * math.atan2(-2.0 * cxy, cyy - cxx)
    c, s = math.cos(alpha), math.sin(alpha)
    r = mx * c + my * s
    if r < 0:
        r, alpha, c, s = -r, alpha + math.pi, -c, -s
    return r, (alpha + math.pi) % (2.0 * math.pi) - math.pi, c, s


@njit(cache=True)
def _sums(xs, ys, i, j):
    """The running sums of points i..j that the orthogonal fit needs (the growing loop extends them)."""
    n, sx, sy, sxx, syy, sxy = 0, 0.0, 0.0, 0.0, 0.0, 0.0
    for k in range(i, j + 1):
        x, y = xs[k], ys[k]
        n += 1
        sx += x
        sy += y
        sxx += x * x
        syy += y * y
        sxy += x * y
    return n, sx, sy, sxx, syy, sxy


@njit(cache=True)
def _seed_ok(xs, ys, i, j, epsilon, delta):
    r, _, c, s = _fit(*_sums(xs, ys, i, j))
    for k in range(i, j + 1):
        x, y = xs[k], ys[k]
        norm = math.hypot(x, y)
        cos_incidence = (x * c + y * s) / norm if (x != 0.0 or y != 0.0) else 0.0
        if cos_incidence <= 1e-9 or r <= 0:
            return False
        rho = r / cos_incidence
        if abs(norm - rho) > delta:
            return False
        if abs(x * c + y * s - r) > epsilon:
            return False
    return True


@njit(cache=True)
def _gap_ok(xs, ys, k, prev, gap):
    return gap < 0 or math.hypot(xs[k] - xs[prev], ys[k] - ys[prev]) <= gap


@njit(cache=True)
def _project(x, y, r, alpha):
    c, s = math.cos(alpha), math.sin(alpha)
    d = x * c + y * s - r
    return x - d * c, y - d * s


@njit(cache=True)
def extract(xs, ys, epsilon, delta, s_num, p_min, l_min, gap):
    """Every segment of one sweep: an (m, COLUMNS) array, one row per segment in the order found."""
    n = xs.shape[0]
    out = np.empty((n // max(p_min, 1) + 1, COLUMNS))
    m = 0
    start = 0
    while start <= n - p_min:
        # Algorithm 2: the first seed window from `start`
        seed = -1
        for i in range(start, n - p_min + 1):
            j = i + s_num - 1
            if j >= n:
                break
            if gap >= 0:
                wide = False
                for k in range(i, j):
                    if math.hypot(xs[k + 1] - xs[k], ys[k + 1] - ys[k]) > gap:
                        wide = True
                        break
                if wide:
                    continue
            if _seed_ok(xs, ys, i, j, epsilon, delta):
                seed = i
                break
        if seed < 0:
            break
        # Algorithm 3: grow it forwards, then backwards down to `start`
        i, j = seed, seed + s_num - 1
        pb, pf = i, j
        cnt, sx, sy, sxx, syy, sxy = _sums(xs, ys, pb, pf)
        r, alpha, c, s = _fit(cnt, sx, sy, sxx, syy, sxy)
        while (pf + 1 < n and _gap_ok(xs, ys, pf + 1, pf, gap)
               and abs(xs[pf + 1] * c + ys[pf + 1] * s - r) < epsilon):
            pf += 1
            x, y = xs[pf], ys[pf]
            cnt += 1
            sx += x
            sy += y
            sxx += x * x
            syy += y * y
            sxy += x * y
            r, alpha, c, s = _fit(cnt, sx, sy, sxx, syy, sxy)
        while (pb - 1 >= start and _gap_ok(xs, ys, pb - 1, pb, gap)
               and abs(xs[pb - 1] * c + ys[pb - 1] * s - r) < epsilon):
            pb -= 1
            x, y = xs[pb], ys[pb]
            cnt += 1
            sx += x
            sy += y
            sxx += x * x
            syy += y * y
            sxy += x * y
            r, alpha, c, s = _fit(cnt, sx, sy, sxx, syy, sxy)
        p0x, p0y = _project(xs[pb], ys[pb], r, alpha)
        p1x, p1y = _project(xs[pf], ys[pf], r, alpha)
        length = math.sqrt((p1x - p0x) ** 2 + (p1y - p0y) ** 2)
        if length >= l_min and (pf - pb + 1) >= p_min:
            out[m, 0], out[m, 1], out[m, 2], out[m, 3] = r, alpha, p0x, p0y
            out[m, 4], out[m, 5], out[m, 6], out[m, 7] = p1x, p1y, pb, pf
            m += 1
            start = pf + 1
        else:
            start = seed + 1
    return out[:m]
