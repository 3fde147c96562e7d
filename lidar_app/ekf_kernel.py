"""The EKF's sequential correction compiled (numba): one wall observation after another, in place.

Why: with NumPy each observation of a scan is a dozen small array operations on the whole n x n covariance, and
the update was the largest part of a LiDAR robot's tick once lines and planning were compiled. The steps are
`EkfSlam.predicted` and the gain and correction of `EkfSlam.update_known` (lidar_app/ekf_slam.py), written on
the five state entries an observation touches: with P = Σ Hᵀ (n x 2, from the pose's and wall j's columns),
S = H P[idx] + Q, K = P S⁻¹, μ += K ν and Σ −= K Pᵀ, which is (I − K H) Σ without forming I − K H.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def update_sequential(mu, sigma, zr, zphi, ids, q_r, q_phi):
    """Correct `mu` and `sigma` in place with observations (zr[k], zphi[k]) of walls ids[k]."""
    n = mu.shape[0]
    h = np.zeros((2, 5))
    idx = np.zeros(5, np.int64)
    ph = np.zeros((n, 2))
    for k in range(ids.shape[0]):
        j = ids[k]
        x, y, th = mu[0], mu[1], mu[2]
        rho, alpha = mu[3 + 2 * j], mu[4 + 2 * j]
        c, s = math.cos(alpha), math.sin(alpha)
        r_hat = rho - (x * c + y * s)
        phi_hat = alpha - th
        h[0, 0], h[0, 1], h[0, 2], h[0, 3], h[0, 4] = -c, -s, 0.0, 1.0, x * s - y * c
        h[1, 0], h[1, 1], h[1, 2], h[1, 3], h[1, 4] = 0.0, 0.0, -1.0, 0.0, 1.0
        if r_hat < 0:
            r_hat, phi_hat = -r_hat, phi_hat + math.pi
            for m in range(5):
                h[0, m] = -h[0, m]
        nu0 = zr[k] - r_hat
        nu1 = _wrap(zphi[k] - _wrap(phi_hat))
        idx[0], idx[1], idx[2], idx[3], idx[4] = 0, 1, 2, 3 + 2 * j, 4 + 2 * j
        for row in range(n):
            a0 = 0.0
            a1 = 0.0
            for m in range(5):
                v = sigma[row, idx[m]]
                a0 += v * h[0, m]
                a1 += v * h[1, m]
            ph[row, 0], ph[row, 1] = a0, a1
        s00, s01, s10, s11 = q_r, 0.0, 0.0, q_phi
        for m in range(5):
            s00 += h[0, m] * ph[idx[m], 0]
            s01 += h[0, m] * ph[idx[m], 1]
            s10 += h[1, m] * ph[idx[m], 0]
            s11 += h[1, m] * ph[idx[m], 1]
        det = s00 * s11 - s01 * s10
        i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
        for row in range(n):
            k0 = ph[row, 0] * i00 + ph[row, 1] * i10
            k1 = ph[row, 0] * i01 + ph[row, 1] * i11
            mu[row] += k0 * nu0 + k1 * nu1
            for col in range(n):
                sigma[row, col] -= k0 * ph[col, 0] + k1 * ph[col, 1]
        mu[2] = _wrap(mu[2])
        for row in range(n):
            for col in range(row + 1, n):
                v = 0.5 * (sigma[row, col] + sigma[col, row])
                sigma[row, col] = v
                sigma[col, row] = v


@njit(cache=True)
def wall_terms(mu, p0x, p0y, p1x, p1y, zr, zphi):
    """For one observed segment (endpoints in the robot frame, line (zr, zphi)) against every known wall j:
    the perpendicular distances of its two world-frame endpoints from the wall's line, their positions along
    the wall (sorted), and the innovation (ν_r, ν_φ) — the per-wall quantities `EkfSlam.associate` tests."""
    n = (mu.shape[0] - 3) // 2
    out = np.empty((n, 6))
    x, y, th = mu[0], mu[1], mu[2]
    c, s = math.cos(th), math.sin(th)
    q0x, q0y = x + c * p0x - s * p0y, y + s * p0x + c * p0y
    q1x, q1y = x + c * p1x - s * p1y, y + s * p1x + c * p1y
    for j in range(n):
        rho, alpha = mu[3 + 2 * j], mu[4 + 2 * j]
        nx, ny = math.cos(alpha), math.sin(alpha)
        out[j, 0] = abs(q0x * nx + q0y * ny - rho)
        out[j, 1] = abs(q1x * nx + q1y * ny - rho)
        a, b = -q0x * ny + q0y * nx, -q1x * ny + q1y * nx
        out[j, 2], out[j, 3] = min(a, b), max(a, b)
        r_hat = rho - (x * nx + y * ny)
        phi_hat = alpha - th
        if r_hat < 0:
            r_hat, phi_hat = -r_hat, phi_hat + math.pi
        out[j, 4] = zr - r_hat
        out[j, 5] = _wrap(zphi - _wrap(phi_hat))
    return out


@njit(cache=True)
def predict(mu, sigma, v, omega, dt, var_v, var_w, floor):
    """Algorithm 4's lines 1-4 in place: `lidar_app.ekf_slam.motion`'s pose change and Jacobians (the ω = 0 case
    a straight line), Σ's pose rows and columns through G, and R = V diag(var_v, var_w) Vᵀ + floor·I."""
    th = mu[2]
    s0, c0 = math.sin(th), math.cos(th)
    if abs(omega) < 1e-9:
        dx, dy, dth = v * dt * c0, v * dt * s0, 0.0
        g02, g12 = -v * dt * s0, v * dt * c0
        v00, v01 = dt * c0, -0.5 * v * dt * dt * s0
        v10, v11 = dt * s0, 0.5 * v * dt * dt * c0
    else:
        th1 = th + omega * dt
        s1, c1 = math.sin(th1), math.cos(th1)
        q = v / omega
        dx, dy, dth = -q * s0 + q * s1, q * c0 - q * c1, omega * dt
        g02, g12 = -q * c0 + q * c1, -q * s0 + q * s1
        v00, v01 = (s1 - s0) / omega, v * (s0 - s1) / omega ** 2 + q * c1 * dt
        v10, v11 = (c0 - c1) / omega, -v * (c0 - c1) / omega ** 2 + q * s1 * dt
    v20, v21 = 0.0, dt
    mu[0] += dx
    mu[1] += dy
    mu[2] = _wrap(mu[2] + dth)
    n = mu.shape[0]
    # G = I + g (only entries (0, 2) and (1, 2)): rows 0 and 1 gain g·row 2, then columns 0 and 1 gain g·column 2
    for col in range(n):
        sigma[0, col] += g02 * sigma[2, col]
        sigma[1, col] += g12 * sigma[2, col]
    for row in range(n):
        sigma[row, 0] += g02 * sigma[row, 2]
        sigma[row, 1] += g12 * sigma[row, 2]
    vj = ((v00, v01), (v10, v11), (v20, v21))
    for a in range(3):
        for b in range(3):
            sigma[a, b] += vj[a][0] * var_v * vj[b][0] + vj[a][1] * var_w * vj[b][1] + (floor if a == b else 0.0)


@njit(cache=True)
def associate_endpoints(mu, obs, st_lo, st_hi, st_first, st_count, dist_m, angle_rad, max_gap_m):
    """`EkfSlam.associate` for a whole scan in the default mode (endpoints, no gate), from the same state: for
    each observation row (p0x, p0y, p1x, p1y, r, φ) the wall index or -1 (a new wall). Wall j's seen stretches are
    st_lo/st_hi[st_first[j] : st_first[j] + st_count[j]]; max_gap_m < 0 is no gap limit. Same tests, same order
    and the same arithmetic as the Python, so the same choices."""
    k = obs.shape[0]
    out = np.full(k, -1, np.int64)
    for i in range(k):
        terms = wall_terms(mu, obs[i, 0], obs[i, 1], obs[i, 2], obs[i, 3], obs[i, 4], obs[i, 5])
        best, best_cost = -1, np.inf
        for j in range(terms.shape[0]):
            e0, e1, a, b, _, nu_phi = terms[j, 0], terms[j, 1], terms[j, 2], terms[j, 3], terms[j, 4], terms[j, 5]
            if not max(e0, e1) < dist_m:
                continue
            cost = 0.5 * (e0 + e1)
            gap = np.inf
            for m in range(st_first[j], st_first[j] + st_count[j]):
                g = max(0.0, a - st_hi[m], st_lo[m] - b)
                if g < gap:
                    gap = g
            if max_gap_m >= 0 and gap > max_gap_m:
                continue
            cost += gap
            if abs(nu_phi) > angle_rad:
                continue
            if cost < best_cost:
                best, best_cost = j, cost
        out[i] = best
    return out
