"""A differential-drive body in the arena: the dissertation's kinematic model (section 6.4, equation 8).

The model is ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω with v and ω both capped. A step of dt is integrated exactly along
the arc the two wheels trace (a straight line when ω = 0), the same motion the EKF's prediction assumes, so any
difference between the filter and the world comes from noise and walls, not from the integrator.

The body is a disc that cannot overlap a wall, a gate (it is too tall to pass under one) or the arena border:
a step that would overlap one is cut short where the disc touches it (found by bisection along the arc), the
heading still turns. The wheel encoders report what the body actually did, plus Gaussian noise whose standard
deviation grows with the speeds (`OdometryNoise`); that report is the EKF's control input.

Time steps are integer microseconds, like `world.clock`. Independent of the humanoid `world.body`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from world.arena import FREE, Arena

V_MAX_MPS = 0.20          # m/s, forward speed cap (no reversing)
OMEGA_MAX_RPS = 1.5       # rad/s, turn rate cap
RADIUS_M = 0.07           # m, body disc radius (a small LiDAR robot, narrower than a 25 cm cell)
_MAX_SUBSTEP_M = 0.02     # m, collision checks at least this often along a step
_BISECT = 12              # bisections of a blocked sub-step: ~5 um at 2 cm


@dataclass(frozen=True)
class OdometryNoise:
    """Encoder noise per step: sigma_v = v_frac·|v| + v_floor (m/s), sigma_ω = w_frac·|ω| + w_per_v·|v| + w_floor
    (rad/s). Drawn independently every step, so its effect on the pose grows with the distance driven."""

    v_frac: float = 0.05
    v_floor: float = 0.002
    w_frac: float = 0.05
    w_per_v: float = 0.10
    w_floor: float = 0.002

    def sigmas(self, v: float, omega: float) -> tuple[float, float]:
        return (self.v_frac * abs(v) + self.v_floor,
                self.w_frac * abs(omega) + self.w_per_v * abs(v) + self.w_floor)


NO_ODOMETRY_NOISE = OdometryNoise(0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Odometry:
    """What the encoders report for one step: speeds (m/s, rad/s) over `dt_us`, and whether a wall stopped us."""

    v: float
    omega: float
    dt_us: int
    bumped: bool


def arc(pose: tuple[float, float, float], v: float, omega: float, dt: float) -> tuple[float, float, float]:
    """Exact integration of equation 8 over dt with constant v, ω; ω = 0 is the straight-line limit."""
    x, y, th = pose
    if abs(omega) < 1e-9:
        return (x + v * dt * math.cos(th), y + v * dt * math.sin(th), th)
    r = v / omega
    th2 = th + omega * dt
    return (x - r * math.sin(th) + r * math.sin(th2), y + r * math.cos(th) - r * math.cos(th2), th2)


def wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class DiffDrive:
    """One differential-drive robot: true pose, speed caps, collisions and noisy odometry."""

    def __init__(self, arena: Arena, rng: np.random.Generator, pose: tuple[float, float, float] | None = None, *,
                 v_max: float = V_MAX_MPS, omega_max: float = OMEGA_MAX_RPS, radius_m: float = RADIUS_M,
                 noise: OdometryNoise = OdometryNoise()) -> None:
        self.arena = arena
        self.rng = rng
        self.v_max, self.omega_max, self.radius_m = float(v_max), float(omega_max), float(radius_m)
        self.noise = noise
        start = arena.start_pose() if pose is None else pose
        self.pose: tuple[float, float, float] = (float(start[0]), float(start[1]), wrap(float(start[2])))
        if self.collides(self.pose[0], self.pose[1]):
            raise ValueError(f"pose ({self.pose[0]:.3f}, {self.pose[1]:.3f}) overlaps a wall, gate or the border")
        self.distance_m = 0.0
        self.bumps = 0

    def cap(self, v: float, omega: float) -> tuple[float, float]:
        """The dissertation caps both speeds; we also never drive backwards (the LiDAR robot turns instead)."""
        return (min(max(float(v), 0.0), self.v_max), min(max(float(omega), -self.omega_max), self.omega_max))

    def collides(self, x: float, y: float) -> bool:
        """Does the disc at (x, y) overlap the border or any wall/gate cell?"""
        a, rad = self.arena, self.radius_m
        if x - rad < 0 or y - rad < 0 or x + rad > a.width_m or y + rad > a.height_m:
            return True
        c0, c1 = max(int((x - rad) / a.cell_m), 0), min(int((x + rad) / a.cell_m), a.cols - 1)
        r0 = max(a.rows - 1 - int((y + rad) / a.cell_m), 0)
        r1 = min(a.rows - 1 - int((y - rad) / a.cell_m), a.rows - 1)
        for r in range(r0, r1 + 1):
            for c in range(c0, c1 + 1):
                if a.grid[r, c] == FREE:
                    continue
                x0, x1 = c * a.cell_m, (c + 1) * a.cell_m
                y0, y1 = (a.rows - 1 - r) * a.cell_m, (a.rows - r) * a.cell_m
                nx, ny = min(max(x, x0), x1), min(max(y, y0), y1)
                if (nx - x) ** 2 + (ny - y) ** 2 < rad * rad:
                    return True
        return False

    def _blocked(self, x: float, y: float, start: tuple[float, float, float],
                 others: Sequence[tuple[float, float]]) -> bool:
        """A wall, gate or the border overlaps the disc at (x, y), or it is nearer than two radii to another robot
        (the same disc) and nearer than it was at `start`: the humanoids' rule (world.body), moving apart is free."""
        if self.collides(x, y):
            return True
        reach = 2.0 * self.radius_m
        for px, py in others:
            d_new = math.hypot(x - px, y - py)
            if d_new < reach and d_new < math.hypot(start[0] - px, start[1] - py):
                return True
        return False

    def step(self, dt_us: int, v: float, omega: float, others: Sequence[tuple[float, float]] = ()) -> Odometry:
        """Drive for dt_us with the commanded speeds (capped); returns the noisy encoder report. `others` are the
        other robots' centres: the disc stops where it would touch one (the step is cut short like at a wall)."""
        if dt_us <= 0:
            raise ValueError(f"dt_us must be positive, got {dt_us}")
        dt = dt_us / 1e6
        v, omega = self.cap(v, omega)
        start = self.pose
        n = max(1, int(math.ceil(v * dt / _MAX_SUBSTEP_M)))
        done, bumped = 0.0, False
        for i in range(1, n + 1):
            frac = i / n
            x, y, _ = arc(start, v, omega, dt * frac)
            if self._blocked(x, y, start, others):
                lo, hi = done, frac
                for _ in range(_BISECT):
                    mid = 0.5 * (lo + hi)
                    mx, my, _ = arc(start, v, omega, dt * mid)
                    if self._blocked(mx, my, start, others):
                        hi = mid
                    else:
                        lo = mid
                done, bumped = lo, True
                break
            done = frac
        x, y, _ = arc(start, v, omega, dt * done)
        self.pose = (x, y, wrap(start[2] + omega * dt))
        travelled = v * dt * done
        self.distance_m += travelled
        if bumped:
            self.bumps += 1
        v_true = travelled / dt
        sv, sw = self.noise.sigmas(v_true, omega)
        v_odo = v_true + (self.rng.normal(0.0, sv) if sv > 0 else 0.0)
        w_odo = omega + (self.rng.normal(0.0, sw) if sw > 0 else 0.0)
        return Odometry(v_odo, w_odo, int(dt_us), bumped)
