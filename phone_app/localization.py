"""Integer particle filter (paper section 5.1) and odometry-only dead reckoning.

State per particle: x, y in mm, heading in bau (65536/turn), weight as an integer share of WEIGHT_TOTAL.
- predict(kind, steps): per completed walking step, the mean motion of that step kind plus noise from IntRng
  (Irwin-Hall normals), including the humanoid's side step. Noise matches the body's documented default profile,
  slightly inflated for its per-robot systematic bias.
- update(result, map): the paper's scheme, "a certainty factor in the camera data and a constant decay":
  w <- w * (256 - decay_q8) / 256 + gain, gain = mean weight * sum over observations of (certainty x match) scaled
  by gain_q8. Match of a wall/gate detection: 256 if its end point falls in a mapped landmark cell, 128 in a cell
  next to one, 0 otherwise; of a border contact: how close its end point is to the known arena outline (the
  vision never maps the border, but the arena is a known 4 m x 4 m field); free rays crossing mapped landmarks in
  a particle's frame scale its weight down. The decay term is a floor that keeps a noisy camera from collapsing
  the cloud.
- resample: select-with-replacement after each update with observations (paper, after Rekleitis) by default;
  option "systematic" gated by N_eff < N/2; option random-particle recovery (augmented MCL style, integer EMAs).
- estimate(): weighted average (paper) or "cluster" (best heading/position bin, as AMCL does).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from phone_app import budget
from phone_app.fixedpoint import IntRng, atan2_bau, bau_from_deg, cos_q14, sin_q14, wrap_bau

WEIGHT_TOTAL = 1 << 20


@dataclass(frozen=True)
class StepModel:
    """Mean and sd of one step: forward mm, left mm, turn bau; plus heading drift sd (bau)."""

    forward_mm: int = 0
    left_mm: int = 0
    turn_bau: int = 0
    sd_forward_mm: int = 0
    sd_left_mm: int = 0
    sd_turn_bau: int = 0


def default_motion_profile() -> dict[str, StepModel]:
    """The body's default noise profile (issue 5): forward 5 cm sd 30 %, drift sd 3 deg/step, side 3 cm sd 1 cm,
    turn 15 deg sd 4 deg, crawl 2 cm sd 1 cm; forward/back sd inflated to 18 mm for the +-10 % per-robot bias."""
    drift = bau_from_deg(3.0)
    turn = bau_from_deg(15.0)
    return {
        "forward": StepModel(50, 0, 0, 18, 0, drift),
        "back": StepModel(-50, 0, 0, 18, 0, drift),
        "side_left": StepModel(0, 30, 0, 4, 11, drift),
        "side_right": StepModel(0, -30, 0, 4, 11, drift),
        "turn_left": StepModel(0, 0, turn, 5, 5, bau_from_deg(4.0)),
        "turn_right": StepModel(0, 0, -turn, 5, 5, bau_from_deg(4.0)),
        "crawl": StepModel(20, 0, 0, 10, 0, drift),
        "stand": StepModel(),
        "getup_front": StepModel(0, 0, 0, 40, 40, bau_from_deg(10.0)),
        "getup_back": StepModel(0, 0, 0, 40, 40, bau_from_deg(10.0)),
    }


@dataclass(frozen=True)
class FilterParams:
    decay_q8: int = 64  # constant decay: 1/4 of the old weight is dropped each update
    gain_q8: int = 64
    near_match_q8: int = 128  # match value for a detection in a cell next to a landmark
    border_tolerance_mm: int = 100  # border match falls linearly to 0 at this miss (+ range/16)
    free_ray_penalty_q8: int = 32  # weight x (256 - 32 k)/256 when free rays cross mapped landmarks k times
    free_ray_floor_q8: int = 32
    free_ray_step_mm: int = 125
    resampler: str = "select"  # "select" (paper) | "systematic" (N_eff gated)
    recovery_permille: int = 0  # 0 = off; share of particles replaced by random ones when lost
    estimator: str = "mean"  # "mean" (paper) | "cluster"
    use_border: bool = True
    profile: dict[str, StepModel] = field(default_factory=default_motion_profile)


class ParticleFilter:
    def __init__(self, n: int, start_pose_mm_bau, seed: int, params: FilterParams | None = None,
                 start_sd_mm: int = 20, start_sd_bau: int = 182) -> None:
        if int(n) < 1:
            raise ValueError(f"ParticleFilter: need at least one particle, got {n}")
        self.params = params or FilterParams()
        if self.params.resampler not in ("select", "systematic"):
            raise ValueError(f"ParticleFilter: unknown resampler {self.params.resampler!r}")
        if self.params.estimator not in ("mean", "cluster"):
            raise ValueError(f"ParticleFilter: unknown estimator {self.params.estimator!r}")
        self.n = int(n)
        self.rng = IntRng(seed, lanes=max(1, self.n))
        x, y, th = (int(v) for v in start_pose_mm_bau)
        self.x = x + self.rng.normal(self.n, start_sd_mm)
        self.y = y + self.rng.normal(self.n, start_sd_mm)
        self.th = wrap_bau(th + self.rng.normal(self.n, start_sd_bau))
        self.w = np.full(self.n, WEIGHT_TOTAL // self.n, dtype=np.int64)
        self.cost = budget.DEFAULT_COST
        self.last_cycles = 0
        self.resample_count = 0
        self.recovered = 0
        self._ema_slow = 0
        self._ema_fast = 0
        self.odometry = DeadReckoning((x, y, th), self.params.profile)

    # -- motion ---------------------------------------------------------------------------------------------------
    def predict(self, kind: str, steps: int = 1) -> int:
        """Move every particle by `steps` steps of `kind`; returns modelled cycles."""
        model = self.params.profile.get(kind)
        if model is None:
            raise ValueError(f"ParticleFilter.predict: unknown motion kind {kind!r}")
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"ParticleFilter.predict: steps must be >= 0, got {steps}")
        n = self.n
        for _ in range(steps):
            half_turn = (model.turn_bau + self.rng.normal(n, model.sd_turn_bau)) >> 1
            self.th = wrap_bau(self.th + half_turn)
            fwd = model.forward_mm + self.rng.normal(n, model.sd_forward_mm)
            left = model.left_mm + self.rng.normal(n, model.sd_left_mm)
            c, s = cos_q14(self.th), sin_q14(self.th)
            self.x = self.x + ((fwd * c - left * s) >> 14)
            self.y = self.y + ((fwd * s + left * c) >> 14)
            self.th = wrap_bau(self.th + half_turn)
        self.odometry.predict(kind, steps)
        self.last_cycles = self.cost.predict(n, steps)
        return self.last_cycles

    def dead_reckoning(self) -> tuple[int, int, int]:
        """The odometry-only pose (mean step motion, no camera): the metrics' baseline."""
        return self.odometry.estimate()

    def resize(self, n: int) -> None:
        """Change the particle count (budget degradation): keep the heaviest, or duplicate by resampling."""
        n = int(n)
        if n < 1:
            raise ValueError(f"ParticleFilter.resize: need at least one particle, got {n}")
        if n == self.n:
            return
        idx = self._select(n)
        self.x, self.y, self.th = self.x[idx], self.y[idx], self.th[idx]
        self.n = n
        self.w = np.full(n, WEIGHT_TOTAL // n, dtype=np.int64)
        if self.rng.lanes < n:
            self.rng = IntRng(int(self.rng.u32(1)[0]), lanes=n)

    # -- measurement ----------------------------------------------------------------------------------------------
    def update(self, result, recency_map) -> int:
        """Weight update from one frame; resamples when there was evidence. Returns modelled cycles."""
        p = self.params
        n = self.n
        rows, cols, cell = recency_map.rows, recency_map.cols, recency_map.cell_mm
        occ = recency_map.grid > 0
        score_grid = _match_grid(occ, p.near_match_q8)
        score = np.zeros(n, dtype=np.int64)
        n_obs = 0
        ray_cells = 0
        keep_q8 = np.full(n, 256, dtype=np.int64)
        marks = [d for d in result.detections if d.cls in ("wall", "gate")]
        depth = recency_map.depth_mm
        if marks and occ.any():
            rng = np.array([d.range_mm for d in marks], dtype=np.int64) + depth
            bear = np.array([d.bearing_bau for d in marks], dtype=np.int64)
            cert = np.array([d.certainty for d in marks], dtype=np.int64)
            ang = self.th[:, None] + bear[None, :]
            ex = self.x[:, None] + ((rng[None, :] * cos_q14(ang)) >> 14)
            ey = self.y[:, None] + ((rng[None, :] * sin_q14(ang)) >> 14)
            r = (rows - 1) - ey // cell
            c = ex // cell
            inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
            m = np.where(inside, score_grid[np.clip(r, 0, rows - 1), np.clip(c, 0, cols - 1)], 0)
            score += (m * cert[None, :]).sum(axis=1) >> 8
            n_obs += len(marks)
        if p.use_border and result.border_rays:
            br = np.array(result.border_rays, dtype=np.int64)
            expected = _border_distance(self.x, self.y, self.th[:, None] + br[None, :, 0], cols * cell, rows * cell)
            miss = np.abs(expected - br[None, :, 1])
            tol = p.border_tolerance_mm + (br[None, :, 1] >> 4)  # range error grows with range (~3 % at 2 m)
            m = (np.maximum(0, tol - miss) << 8) // tol
            score += (m * br[None, :, 2]).sum(axis=1) >> 8
            n_obs += len(result.border_rays)
        if result.free_rays and occ.any():
            fr = np.array(result.free_rays, dtype=np.int64)
            step = p.free_ray_step_mm
            k = np.arange(1, int(fr[:, 1].max()) // step + 1, dtype=np.int64) * step  # (K,)
            if k.size:
                ang = self.th[:, None] + fr[None, :, 0]  # (n, R)
                cs, sn = cos_q14(ang), sin_q14(ang)
                ex = self.x[:, None, None] + ((k[None, None, :] * cs[..., None]) >> 14)
                ey = self.y[:, None, None] + ((k[None, None, :] * sn[..., None]) >> 14)
                valid = k[None, None, :] <= fr[None, :, 1, None]
                r = (rows - 1) - ey // cell
                c = ex // cell
                inside = valid & (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
                crossed = inside & occ[np.clip(r, 0, rows - 1), np.clip(c, 0, cols - 1)]
                crossings = crossed.sum(axis=(1, 2)).astype(np.int64)
                keep_q8 = np.maximum(p.free_ray_floor_q8, 256 - crossings * p.free_ray_penalty_q8)
                ray_cells += int(valid.sum())
                n_obs += len(result.free_rays)
        cycles = self.cost.update(n, n_obs, ray_cells // max(1, n) if ray_cells else 0)
        if n_obs:
            mean_w = WEIGHT_TOTAL // n
            gain = (score * mean_w * p.gain_q8) >> 16
            w = ((((self.w * (256 - p.decay_q8)) >> 8) + gain) * keep_q8) >> 8
            self.w = _normalise(w)
            self._track_health(int(score.max()))
            cycles += self._resample_if_needed()
            if p.recovery_permille:
                self._recover(rows * cell, cols * cell)
        self.last_cycles = cycles
        return cycles

    def _track_health(self, best_score: int) -> None:
        if self._ema_slow == 0:
            self._ema_slow = self._ema_fast = best_score << 8
            return
        self._ema_slow += ((best_score << 8) - self._ema_slow) >> 6
        self._ema_fast += ((best_score << 8) - self._ema_fast) >> 3

    def _recover(self, height_mm: int, width_mm: int) -> None:
        """Replace a share of particles by random poses when recent evidence is much worse than the long-run."""
        if self._ema_fast * 2 >= self._ema_slow:
            return
        k = max(1, self.n * self.params.recovery_permille // 1000)
        idx = self.rng.below(k, self.n)
        self.x[idx] = self.rng.below(k, width_mm)
        self.y[idx] = self.rng.below(k, height_mm)
        self.th[idx] = self.rng.below(k, 65536)
        self.recovered += k
        self._ema_fast = self._ema_slow

    def neff(self) -> int:
        """Effective sample size 1 / sum(w^2) with weights as shares of WEIGHT_TOTAL (integer)."""
        s2 = int(((self.w >> 4) * (self.w >> 4)).sum())
        return ((WEIGHT_TOTAL >> 4) * (WEIGHT_TOTAL >> 4)) // max(1, s2)

    def _select(self, count: int) -> np.ndarray:
        cum = np.cumsum(self.w)
        total = int(cum[-1])
        if self.params.resampler == "systematic":
            stride = max(1, total // count)
            start = int(self.rng.below(1, stride)[0])
            pos = start + np.arange(count, dtype=np.int64) * stride
        else:
            pos = self.rng.below(count, total)
        return np.minimum(np.searchsorted(cum, pos, side="right"), self.n - 1)

    def _resample_if_needed(self) -> int:
        if self.params.resampler == "systematic" and self.neff() * 2 >= self.n:
            return 0
        idx = self._select(self.n)
        self.x, self.y, self.th = self.x[idx], self.y[idx], self.th[idx]
        self.w = np.full(self.n, WEIGHT_TOTAL // self.n, dtype=np.int64)
        self.resample_count += 1
        return self.cost.resample(self.n)

    # -- estimate -------------------------------------------------------------------------------------------------
    def estimate(self) -> tuple[int, int, int]:
        """(x_mm, y_mm, theta_bau): weighted mean (paper) or mean of the heaviest cluster."""
        if self.params.estimator == "cluster":
            sel = self._best_cluster()
            return _weighted_pose(self.x[sel], self.y[sel], self.th[sel], self.w[sel])
        return _weighted_pose(self.x, self.y, self.th, self.w)

    def _best_cluster(self) -> np.ndarray:
        bx, by, bt = self.x // 250, self.y // 250, wrap_bau(self.th + 4096) >> 13
        key = (bx + 64) * 1_000_000 + (by + 64) * 100 + bt
        uniq, inv = np.unique(key, return_inverse=True)
        wsum = np.zeros(len(uniq), dtype=np.int64)
        np.add.at(wsum, inv, self.w)
        best = int(np.argmax(wsum))
        cx, cy, ct = _weighted_pose(self.x[inv == best], self.y[inv == best], self.th[inv == best],
                                    self.w[inv == best])
        dth = ((self.th - ct + 32768) & 0xFFFF) - 32768
        near = (np.abs(self.x - cx) <= 250) & (np.abs(self.y - cy) <= 250) & (np.abs(dth) <= 5461)
        return near if near.any() else inv == best


def _match_grid(occ: np.ndarray, near_q8: int) -> np.ndarray:
    """256 on landmark cells, near_q8 on their 8-neighbours, 0 elsewhere (int64)."""
    o = occ.astype(np.int64)
    pad = np.pad(o, 1)
    neigh = np.zeros_like(o)
    rows, cols = o.shape
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                neigh = np.maximum(neigh, pad[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols])
    return np.where(o > 0, 256, neigh * near_q8)


def _border_distance(x, y, ang, width_mm: int, height_mm: int) -> np.ndarray:
    """Distance (mm) along heading `ang` from (x, y) to the arena outline (ray/box exit), integer divisions only.

    x, y: (n,) particle positions; ang: (n, R) ray angles in bau -> (n, R). Particles outside the box get 0.
    """
    c = cos_q14(ang)
    s = sin_q14(ang)
    xx = x[:, None]
    yy = y[:, None]
    big = 1 << 40
    tx = np.where(c > 0, ((width_mm - xx) << 14) // np.where(c > 0, c, 1),
                  np.where(c < 0, ((-xx) << 14) // np.where(c < 0, c, -1), big))
    ty = np.where(s > 0, ((height_mm - yy) << 14) // np.where(s > 0, s, 1),
                  np.where(s < 0, ((-yy) << 14) // np.where(s < 0, s, -1), big))
    return np.maximum(0, np.minimum(tx, ty))


def _normalise(w: np.ndarray) -> np.ndarray:
    total = int(w.sum())
    n = w.shape[0]
    if total <= 0:
        return np.full(n, WEIGHT_TOTAL // n, dtype=np.int64)
    return (w * WEIGHT_TOTAL) // total


def _weighted_pose(x, y, th, w) -> tuple[int, int, int]:
    total = int(w.sum())
    if total <= 0:
        w = np.ones_like(x)
        total = int(w.shape[0])
    wx = int((x * w).sum()) // total
    wy = int((y * w).sum()) // total
    ws = w >> 6
    sx = int((cos_q14(th) * ws).sum())
    sy = int((sin_q14(th) * ws).sum())
    return wx, wy, int(atan2_bau(sy, sx))


class DeadReckoning:
    """Odometry alone: the mean motion of each completed step, no correction (the metrics' baseline)."""

    def __init__(self, start_pose_mm_bau, profile: dict[str, StepModel] | None = None) -> None:
        self.x, self.y, self.th = (int(v) for v in start_pose_mm_bau)
        self.profile = profile or default_motion_profile()

    def predict(self, kind: str, steps: int = 1) -> None:
        model = self.profile.get(kind)
        if model is None:
            raise ValueError(f"DeadReckoning.predict: unknown motion kind {kind!r}")
        for _ in range(int(steps)):
            self.th = wrap_bau(self.th + (model.turn_bau >> 1))
            c, s = cos_q14(self.th), sin_q14(self.th)
            self.x += (model.forward_mm * c - model.left_mm * s) >> 14
            self.y += (model.forward_mm * s + model.left_mm * c) >> 14
            self.th = wrap_bau(self.th + model.turn_bau - (model.turn_bau >> 1))

    def estimate(self) -> tuple[int, int, int]:
        return self.x, self.y, self.th
