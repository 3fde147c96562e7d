"""EKF-SLAM with line landmarks: the dissertation's Algorithm 4 (Thrun et al.'s EKF-SLAM) on walls.

State μ = (x, y, θ, ρ_1, α_1, ..., ρ_n, α_n): the robot pose and every wall as an infinite line
x·cos α + y·sin α = ρ in the world frame (ρ may be negative; (−ρ, α + π) is the same line, left as it is so the
covariance never needs flipping). A wall is observed as the line (r, φ) in the robot frame that the seeded region
growing returns (lidar_app.lines, r >= 0), with fixed noise Q = diag(σ_r², σ_φ²) as in line 5 of Algorithm 4
(it prints σ, meaning the variances; the dissertation's third, signature component has no use for walls).

Prediction (lines 1-4): the velocity motion model, its ω = 0 limit handled (a straight line), G_t the Jacobian
in the pose, and R_t = V M V^T the odometry noise M = diag(σ_v², σ_ω²) mapped into pose space (V is the Jacobian
in the controls) so the filter trusts the encoders as much as they deserve.

Update (lines 6-19): for each observed wall the predicted measurement is r̂ = ρ − (x cos α + y sin α),
φ̂ = α − θ (flipped to r̂ >= 0, φ̂ + π when the robot is on the far side of the line through the origin); H is its
Jacobian in (x, y, θ, ρ_j, α_j); K = Σ̄ H^T (H Σ̄ H^T + Q)^−1. As printed (lines 18-19) every gain is computed
from the same Σ̄ and the corrections are summed (`update="summed"`, kept as the reproduction: `DISSERTATION`).
That counts the shared pose error once per wall seen in the scan and makes the filter over-confident (mean pose
NEES 4.25 against the 95 % bounds [2.36, 3.72], benchmarks/lidar_nees.py), so the default is
`update="sequential"` (beyond the dissertation): one observation after another, re-linearising each time, which
is the exact Bayesian update when the observations' noises are independent (NEES 3.21, inside the bounds).

A new wall (lines 8-10) is initialised from its first observation and the pose, with its covariance and its
cross-covariance with everything else carried through the Jacobians of that inverse observation. Thrun's
version sets the mean and then runs the same observation through the update with an infinite prior; the result
is the same, without the numerically huge intermediate.

Data association (section 6.6): the endpoints of an observed segment (put in the world frame with the predicted
pose) are compared with each known wall against one threshold, `assoc_dist_m`. The default, "endpoints",
requires both observed endpoints within the threshold of the wall's line, and among such walls takes the one
whose known extent the segment is nearest (perpendicular endpoint distances plus the gap along the wall). A
landmark is the whole infinite line, so two views of one wall with an unseen stretch between them are the same
landmark, and the extent is kept as a list of seen stretches; `assoc_max_gap_m` (beyond, None = off) refuses
a gap wider than that. Perpendicular walls that share a corner are told apart because the far endpoint of one
is far from the other's line; the wall's face must also agree within `assoc_angle_rad`. "endpoint_pairs" is
the literal reading: the mean distance between the paired endpoints under the threshold (it makes a new wall
whenever a wall is seen in a new stretch). Mahalanobis gating (`gate_chi2`, beyond the dissertation, off by
default) further rejects candidates whose innovation is unlikely; an observation near a wall but outside its
gate is dropped rather than made a new wall.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from lidar_app import ekf_kernel
from lidar_app.lines import Line

log = logging.getLogger(__name__)

# The dissertation prints no values. Measured on lidar_app.lines at 0.5 % range noise (docs/lidar.md) the errors
# are sigma 1.2 cm and 1.1° with heavier tails; Q is set half as large again to cover the tails.
SIGMA_R_M = 0.02            # σ_r, m: noise of an observed wall's distance
SIGMA_PHI_RAD = 0.03        # σ_φ, rad: noise of an observed wall's normal angle (about 1.7°)
ASSOC_DIST_M = 0.12         # m: the data association threshold on endpoint distances (under half a 25 cm cell)
ASSOC_ANGLE_RAD = math.radians(15.0)  # rad: an associated wall's normal agrees within this
POSE_NOISE_FLOOR = 1e-10    # m², rad²: added to R_t's diagonal; two noise sources alone leave it rank 2
GATE_CHI2 = None            # Mahalanobis gate on the 2-dof innovation (e.g. 9.21 = 99 %), None = off (dissertation)


class Association(enum.StrEnum):
    ENDPOINTS = "endpoints"
    ENDPOINT_PAIRS = "endpoint_pairs"


class UpdateMode(enum.StrEnum):
    SUMMED = "summed"          # Algorithm 4, lines 16-19
    SEQUENTIAL = "sequential"  # beyond: one observation at a time


@dataclass(frozen=True)
class EkfParams:
    sigma_r_m: float = SIGMA_R_M
    sigma_phi_rad: float = SIGMA_PHI_RAD
    assoc_dist_m: float = ASSOC_DIST_M
    assoc_angle_rad: float = ASSOC_ANGLE_RAD
    assoc_max_gap_m: float | None = None
    association: Association = Association.ENDPOINTS
    gate_chi2: float | None = GATE_CHI2
    update: UpdateMode = UpdateMode.SEQUENTIAL  # beyond: the dissertation's summed update is over-confident


# Algorithm 4 exactly as the dissertation prints it (the reproduction): gains from one prior, corrections summed.
DISSERTATION = EkfParams(update=UpdateMode.SUMMED)


@dataclass(frozen=True)
class Observation:
    """A wall as seen from the robot: the line (r, phi) in the robot frame and its two endpoints there."""

    r: float
    phi: float
    p0: tuple[float, float]
    p1: tuple[float, float]

    @classmethod
    def from_line(cls, line: Line) -> Observation:
        return cls(line.r, line.alpha, line.p0, line.p1)


@dataclass
class WallExtent:
    """What of a wall has been seen: stretches [s0, s1] along its direction (−sin α, cos α), metres, sorted and
    disjoint (stretches closer than `join_m` are one)."""

    stretches: list[list[float]]
    seen: int = 1

    @property
    def s_min(self) -> float:
        return self.stretches[0][0]

    @property
    def s_max(self) -> float:
        return self.stretches[-1][1]

    def gap_to(self, a: float, b: float) -> float:
        return min(max(0.0, a - s1, s0 - b) for s0, s1 in self.stretches)

    def add(self, a: float, b: float, join_m: float) -> None:
        merged: list[list[float]] = []
        for s0, s1 in sorted(self.stretches + [[a, b]]):
            if merged and s0 <= merged[-1][1] + join_m:
                merged[-1][1] = max(merged[-1][1], s1)
            else:
                merged.append([s0, s1])
        self.stretches = merged


@dataclass
class EkfCounters:
    updates: int = 0
    new_walls: int = 0
    gated_out: int = 0


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def motion(pose: np.ndarray, v: float, omega: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Line 2 (the pose change), line 3 (G's 3 x 3 pose block) and V (Jacobian in v, ω) for one step."""
    th = float(pose[2])
    s0, c0 = math.sin(th), math.cos(th)
    if abs(omega) < 1e-9:  # the ω = 0 case: a straight line, and the limits of the Jacobians
        delta = np.array([v * dt * c0, v * dt * s0, 0.0])
        g = np.array([[0.0, 0.0, -v * dt * s0], [0.0, 0.0, v * dt * c0], [0.0, 0.0, 0.0]])
        vj = np.array([[dt * c0, -0.5 * v * dt * dt * s0], [dt * s0, 0.5 * v * dt * dt * c0], [0.0, dt]])
        return delta, g, vj
    th1 = th + omega * dt
    s1, c1 = math.sin(th1), math.cos(th1)
    q = v / omega
    delta = np.array([-q * s0 + q * s1, q * c0 - q * c1, omega * dt])
    g = np.array([[0.0, 0.0, -q * c0 + q * c1], [0.0, 0.0, -q * s0 + q * s1], [0.0, 0.0, 0.0]])
    vj = np.array([[(s1 - s0) / omega, v * (s0 - s1) / omega ** 2 + q * c1 * dt],
                   [(c0 - c1) / omega, -v * (c0 - c1) / omega ** 2 + q * s1 * dt],
                   [0.0, dt]])
    return delta, g, vj


class EkfSlam:
    """One robot's EKF over its pose and the walls it has seen."""

    def __init__(self, pose: Sequence[float], params: EkfParams = EkfParams(),
                 odometry_sigmas: Callable[[float, float], tuple[float, float]] | None = None,
                 pose_cov: np.ndarray | None = None) -> None:
        """`odometry_sigmas(v, ω) -> (σ_v, σ_ω)` is the encoders' noise model (world.diff_drive.OdometryNoise
        .sigmas has that shape); the robot starts where it was deployed, known exactly unless `pose_cov`."""
        self.params = params
        self.mu = np.array([float(pose[0]), float(pose[1]), wrap(float(pose[2]))])
        self.sigma = np.zeros((3, 3)) if pose_cov is None else np.array(pose_cov, float).reshape(3, 3)
        self.odometry_sigmas = odometry_sigmas or (lambda v, w: (0.01 + 0.05 * abs(v), 0.01 + 0.05 * abs(w)))
        self.extents: list[WallExtent] = []
        self.counters = EkfCounters()
        self._q = np.diag([params.sigma_r_m ** 2, params.sigma_phi_rad ** 2])

    @property
    def pose(self) -> tuple[float, float, float]:
        return (float(self.mu[0]), float(self.mu[1]), float(self.mu[2]))

    @property
    def n_walls(self) -> int:
        return (len(self.mu) - 3) // 2

    def wall(self, j: int) -> tuple[float, float]:
        return float(self.mu[3 + 2 * j]), float(self.mu[4 + 2 * j])

    def wall_endpoints(self, j: int) -> tuple[tuple[float, float], tuple[float, float]]:
        rho, alpha = self.wall(j)
        c, s = math.cos(alpha), math.sin(alpha)
        e = self.extents[j]
        return ((rho * c - e.s_min * s, rho * s + e.s_min * c), (rho * c - e.s_max * s, rho * s + e.s_max * c))

    # -- prediction: Algorithm 4, lines 1-4 --

    def predict(self, v: float, omega: float, dt: float) -> None:
        """Lines 1-4: the pose moves by `motion`, Σ = G Σ Gᵀ + R_t (compiled: `ekf_kernel.predict`)."""
        sv, sw = self.odometry_sigmas(v, omega)
        ekf_kernel.predict(self.mu, self.sigma, float(v), float(omega), float(dt), float(sv * sv), float(sw * sw),
                           POSE_NOISE_FLOOR)

    # -- measurement model --

    def predicted(self, j: int, mu: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """ẑ = (r̂, φ̂) of wall j and H's 2 x 5 block in (x, y, θ, ρ_j, α_j)."""
        m = self.mu if mu is None else mu
        x, y, th = m[0], m[1], m[2]
        rho, alpha = m[3 + 2 * j], m[4 + 2 * j]
        c, s = math.cos(alpha), math.sin(alpha)
        r_hat = rho - (x * c + y * s)
        phi_hat = alpha - th
        h = np.array([[-c, -s, 0.0, 1.0, x * s - y * c], [0.0, 0.0, -1.0, 0.0, 1.0]])
        if r_hat < 0:
            r_hat, phi_hat = -r_hat, phi_hat + math.pi
            h[0] = -h[0]
        return np.array([r_hat, wrap(phi_hat)]), h

    def _innovation(self, z: Observation, j: int, mu: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        z_hat, h = self.predicted(j, mu)
        return np.array([z.r - z_hat[0], wrap(z.phi - z_hat[1])]), h

    def _full_h(self, j: int, h5: np.ndarray) -> np.ndarray:
        n = len(self.mu)
        h = np.zeros((2, n))
        h[:, :3] = h5[:, :3]
        h[:, 3 + 2 * j:5 + 2 * j] = h5[:, 3:]
        return h

    # -- data association (section 6.6) --

    def _world_endpoints(self, z: Observation) -> tuple[np.ndarray, np.ndarray]:
        x, y, th = self.mu[0], self.mu[1], self.mu[2]
        c, s = math.cos(th), math.sin(th)
        return tuple(np.array([x + c * p[0] - s * p[1], y + s * p[0] + c * p[1]]) for p in (z.p0, z.p1))

    def associate(self, z: Observation) -> tuple[int | None, bool]:
        """(wall index or None for a new wall, rejected-by-gate). Uses the current (predicted) state; the
        per-wall distances and innovations come from `ekf_kernel.wall_terms` (compiled)."""
        if self.n_walls == 0:
            return None, False
        p = self.params
        terms = ekf_kernel.wall_terms(self.mu, float(z.p0[0]), float(z.p0[1]), float(z.p1[0]), float(z.p1[1]),
                                      float(z.r), float(z.phi))
        if p.association is Association.ENDPOINT_PAIRS:
            q0, q1 = self._world_endpoints(z)
            rho, alpha = self.mu[3::2], self.mu[4::2]
            nx, ny = np.cos(alpha), np.sin(alpha)
            lo = np.array([e.s_min for e in self.extents])
            hi = np.array([e.s_max for e in self.extents])
            w0 = np.stack((rho * nx - lo * ny, rho * ny + lo * nx), axis=1)
            w1 = np.stack((rho * nx - hi * ny, rho * ny + hi * nx), axis=1)
            same = np.linalg.norm(w0 - q0, axis=1) + np.linalg.norm(w1 - q1, axis=1)
            swapped = np.linalg.norm(w1 - q0, axis=1) + np.linalg.norm(w0 - q1, axis=1)
            costs = 0.5 * np.minimum(same, swapped)
            candidates = np.flatnonzero(costs < p.assoc_dist_m)
        else:
            e0, e1 = terms[:, 0], terms[:, 1]
            costs = 0.5 * (e0 + e1)
            candidates = np.flatnonzero(np.maximum(e0, e1) < p.assoc_dist_m)
        best, best_cost, gated = None, math.inf, False
        for j in candidates.tolist():
            cost = float(costs[j])
            _, _, a, b, nu_r, nu_phi = terms[j].tolist()
            if p.association is Association.ENDPOINTS:
                gap = self.extents[j].gap_to(a, b)
                if p.assoc_max_gap_m is not None and gap > p.assoc_max_gap_m:
                    continue
                cost += gap
            if abs(nu_phi) > p.assoc_angle_rad:
                continue  # the other face, or a different wall through the same points
            if p.gate_chi2 is not None:
                nu = np.array([nu_r, nu_phi])
                h = self._full_h(j, self.predicted(j)[1])
                s_cov = h @ self.sigma @ h.T + self._q
                m2 = float(nu @ np.linalg.solve(s_cov, nu))
                if m2 > p.gate_chi2:
                    gated = True
                    continue
                cost = m2
            if cost < best_cost:
                best, best_cost = j, cost
        return best, (best is None and gated)

    # -- update: Algorithm 4, lines 6-19 --

    def observe(self, observations: Sequence[Observation | Line]) -> list[int | None]:
        """Associate, update with the known walls, then add the new ones; returns each observation's wall index
        (None when gated out)."""
        obs = [o if isinstance(o, Observation) else Observation.from_line(o) for o in observations]
        assoc = self._associate_scan(obs)
        known = [(z, j) for z, (j, _) in zip(obs, assoc, strict=True) if j is not None]
        self.update_known([z for z, _ in known], [j for _, j in known])
        out: list[int | None] = []
        for z, (j, gated) in zip(obs, assoc, strict=True):
            if j is None and gated:
                self.counters.gated_out += 1
                out.append(None)
                continue
            if j is None:
                j = self.add_wall(z)
            self._extend(j, z)
            out.append(j)
        return out

    def _associate_scan(self, obs: list[Observation]) -> list[tuple[int | None, bool]]:
        """`associate` for every observation of a scan; the default mode (endpoints, no gate) in one compiled call
        (`ekf_kernel.associate_endpoints`, the same choices), the others observation by observation."""
        p = self.params
        if p.association is not Association.ENDPOINTS or p.gate_chi2 is not None or not obs or not self.n_walls:
            return [self.associate(z) for z in obs]
        rows = np.array([(z.p0[0], z.p0[1], z.p1[0], z.p1[1], z.r, z.phi) for z in obs], dtype=float)
        stretches = [st for e in self.extents for st in e.stretches]
        counts = np.array([len(e.stretches) for e in self.extents], dtype=np.int64)
        first = np.concatenate(([0], np.cumsum(counts)[:-1])).astype(np.int64)
        lo = np.array([a for a, _ in stretches], dtype=float)
        hi = np.array([b for _, b in stretches], dtype=float)
        gap = -1.0 if p.assoc_max_gap_m is None else float(p.assoc_max_gap_m)
        ids = ekf_kernel.associate_endpoints(self.mu, rows, lo, hi, first, counts, float(p.assoc_dist_m),
                                             float(p.assoc_angle_rad), gap)
        return [(None if j < 0 else int(j), False) for j in ids.tolist()]

    def update_known(self, zs: Sequence[Observation], ids: Sequence[int]) -> None:
        """The EKF correction with given correspondences (the known-correspondence form of Algorithm 4)."""
        if not zs:
            return
        if self.params.update is UpdateMode.SEQUENTIAL:  # compiled: lidar_app.ekf_kernel
            ekf_kernel.update_sequential(self.mu, self.sigma, np.array([z.r for z in zs]),
                                         np.array([z.phi for z in zs]), np.array(ids, dtype=np.int64),
                                         float(self._q[0, 0]), float(self._q[1, 1]))
        else:
            corr = np.zeros(len(self.mu))
            kh = np.zeros_like(self.sigma)
            for z, j in zip(zs, ids, strict=True):
                nu, h5 = self._innovation(z, j)
                h = self._full_h(j, h5)
                k = self._gain(h)
                corr += k @ nu
                kh += k @ h
            self.mu += corr
            self.sigma = (np.eye(len(self.mu)) - kh) @ self.sigma
            self._tidy()
        self.counters.updates += len(zs)

    def _gain(self, h: np.ndarray) -> np.ndarray:
        ph = self.sigma @ h.T
        return np.linalg.solve(h @ ph + self._q, ph.T).T

    def _tidy(self) -> None:
        self.mu[2] = wrap(self.mu[2])
        self.sigma = 0.5 * (self.sigma + self.sigma.T)

    def add_wall(self, z: Observation) -> int:
        """Lines 8-10 for a wall: its world line from the observation and the pose, with covariances."""
        x, y, th = self.mu[0], self.mu[1], self.mu[2]
        alpha = wrap(z.phi + th)
        c, s = math.cos(alpha), math.sin(alpha)
        rho = z.r + x * c + y * s
        q = -x * s + y * c
        gx = np.array([[c, s, q], [0.0, 0.0, 1.0]])
        gz = np.array([[1.0, q], [0.0, 1.0]])
        n = len(self.mu)
        cross = gx @ self.sigma[:3, :]  # 2 x n
        new = np.zeros((n + 2, n + 2))
        new[:n, :n] = self.sigma
        new[n:, :n] = cross
        new[:n, n:] = cross.T
        new[n:, n:] = gx @ self.sigma[:3, :3] @ gx.T + gz @ self._q @ gz.T
        self.sigma = new
        self.mu = np.concatenate([self.mu, [rho, alpha]])
        d0, d1 = (self._along(p, alpha) for p in self._world_endpoints(z))
        self.extents.append(WallExtent([[min(d0, d1), max(d0, d1)]], 0))
        self.counters.new_walls += 1
        log.debug("new wall %d: rho %.3f alpha %.1f deg", self.n_walls - 1, rho, math.degrees(alpha))
        return self.n_walls - 1

    @staticmethod
    def _along(p: np.ndarray, alpha: float) -> float:
        return float(-p[0] * math.sin(alpha) + p[1] * math.cos(alpha))

    def _extend(self, j: int, z: Observation) -> None:
        """More of a wall seen: its known extent grows to cover the observed endpoints (with the updated pose)."""
        x, y, th = self.mu[:3].tolist()
        alpha = float(self.mu[4 + 2 * j])
        c, s = math.cos(th), math.sin(th)
        na, ca = math.sin(alpha), math.cos(alpha)
        along = [-(x + c * p[0] - s * p[1]) * na + (y + s * p[0] + c * p[1]) * ca for p in (z.p0, z.p1)]
        ext = self.extents[j]
        ext.add(min(along), max(along), self.params.assoc_dist_m)
        ext.seen += 1

    def wall_segments(self, j: int) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """The stretches of wall j seen so far, as world-frame segments (for the map and the pictures)."""
        rho, alpha = self.wall(j)
        c, s = math.cos(alpha), math.sin(alpha)
        return [((rho * c - s0 * s, rho * s + s0 * c), (rho * c - s1 * s, rho * s + s1 * c))
                for s0, s1 in self.extents[j].stretches]


@dataclass(frozen=True)
class WallMap:
    """A snapshot of the walls an EKF holds, for sharing or drawing: (rho, alpha, endpoints, times seen)."""

    walls: list[tuple[float, float, tuple[float, float], tuple[float, float], int]] = field(default_factory=list)


def snapshot(ekf: EkfSlam) -> WallMap:
    return WallMap([(*ekf.wall(j), *ekf.wall_endpoints(j), ekf.extents[j].seen) for j in range(ekf.n_walls)])
