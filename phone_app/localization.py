"""Integer particle filter (paper section 5.1) and odometry-only dead reckoning.

State per particle: x, y in mm, heading in bau (65536/turn), weight as an integer share of WEIGHT_TOTAL.
- predict(kind, steps): per completed walking step, the mean motion of that step kind plus noise from IntRng
  (Irwin-Hall normals), including the humanoid's side step. Noise matches the body's documented default profile,
  slightly inflated for its per-robot systematic bias.
- update(result, map): the paper's "certainty factor in the camera data and a constant decay". Each observation
  gets a match g in 0..256: for a wall/gate detection a Gaussian of the distance from its contact point to the
  nearest mapped landmark cell (sd = sigma_mm + range * sigma_permille / 1024: contacts get worse with range); for
  a border contact a Gaussian of the miss between its range and the particle's ray to the known arena outline
  (the vision never maps the border, but the field is a known rectangle); free rays that cross mapped landmarks
  in a particle's frame count against it. Two readings of the paper's sentence:
  "paper" (default): w <- w * prod (decay + (1 - decay) g)^(certainty/255 * temper): the certainty is how much
  an observation counts, the constant decay `floor_q8` is what an unmatched observation multiplies a weight by;
  computed in the log2 domain with tables (integer). "additive": w <- w (1 - decay_q8) + gain * sum(certainty g),
  a literal decay-plus-reward; measured much weaker (0.9 m vs 0.07 m error on a known map, see docs/perception.md).
- resample: select-with-replacement after each update with observations (paper, after Rekleitis) by default;
  option "systematic" gated by N_eff < N/2; option random-particle recovery (augmented MCL style, integer EMAs).
- estimate(): weighted average (paper) or "cluster" (best heading/position bin, as AMCL does).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from phone_app import budget
from phone_app.faces import quarter_turn_residual
from phone_app.fixedpoint import (
    BAU_PER_TURN,
    IntRng,
    atan2_bau,
    bau_from_deg,
    cos_q14,
    isqrt_array,
    sin_q14,
    wrap_bau,
    wrap_bau_signed,
)

# Index clamps below are np.minimum(np.maximum(...)), not np.clip: the same integers, and on a hundred particles
# np.clip's own argument handling costs three times the clamping.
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


def default_motion_profile(turn_xy_sd_mm: int = 15) -> dict[str, StepModel]:
    """The body's default noise profile (issue 5): forward 5 cm sd 30 %, drift sd 3 deg/step, side 3 cm sd 1 cm,
    turn 15 deg sd 4 deg, crawl 2 cm sd 1 cm. Forward/back sd is the body's 15 mm, not inflated for its +-10 %
    per-robot bias: a bias is not noise (the cloud would still drift with it, only wider), and the wider cloud
    agreed on fewer detections' cells, so it mapped less (docs/perception.md).
    A turn in place also shuffles the feet: turn_xy_sd_mm of position noise keeps the cloud able to correct a
    position error while the robot only turns (with 5 mm the cloud froze on a corner and lost its heading)."""
    drift = bau_from_deg(3.0)
    turn = bau_from_deg(15.0)
    return {
        "forward": StepModel(50, 0, 0, 15, 0, drift),
        "back": StepModel(-50, 0, 0, 15, 0, drift),
        "side_left": StepModel(0, 30, 0, 4, 11, drift),
        "side_right": StepModel(0, -30, 0, 4, 11, drift),
        "turn_left": StepModel(0, 0, turn, turn_xy_sd_mm, turn_xy_sd_mm, bau_from_deg(4.0)),
        "turn_right": StepModel(0, 0, -turn, turn_xy_sd_mm, turn_xy_sd_mm, bau_from_deg(4.0)),
        "crawl": StepModel(20, 0, 0, 10, 0, drift),
        "stand": StepModel(),
        "getup_front": StepModel(0, 0, 0, 40, 40, bau_from_deg(10.0)),
        "getup_back": StepModel(0, 0, 0, 40, 40, bau_from_deg(10.0)),
    }


@dataclass(frozen=True)
class FilterParams:
    decay_q8: int = 64  # additive weighting: 1/4 of the old weight is dropped each update
    gain_q8: int = 64  # additive weighting: gain per unit of certainty-weighted match
    sigma_mm: int = 50  # match sd of a contact point: sigma_mm + range * sigma_permille / 1024
    sigma_permille: int = 60
    weighting: str = "paper"  # "paper" (multiplicative reading) | "additive" (decay + gain reading); see docstring
    # paper weighting: log-likelihood x 128/256 (a tempered likelihood). The paper's amount chosen for both methods
    # is 64 (phone_app.method's `sharper-likelihood` switch): with faces and the border as well as the contacts,
    # a quarter left the cloud trailing the evidence, which kept detections off the map and slowed the cover.
    temper_q8: int = 128
    floor_q8: int = 24  # paper weighting: the constant decay factor of an unmatched observation, 24/256
    free_ray_penalty_q8: int = 32  # weight x (256 - 32 k)/256 when free rays cross mapped landmarks k times
    free_ray_floor_q8: int = 32
    free_ray_step_mm: int = 125
    resampler: str = "select"  # "select" (paper) | "systematic" (N_eff gated)
    recovery_permille: int = 0  # 0 = off; share of particles replaced by random ones when lost
    estimator: str = "mean"  # "mean" (paper) | "cluster"
    use_border: bool = True
    border_weight_q8: int = 256  # border contacts' certainty x this / 256 (the outline is exact; landmarks are not)
    match_min_recency: int = 1  # landmarks below this recency are not matched (1 = every landmark)
    # Straight faces (phone_app.faces) tell the heading modulo a quarter turn without any map. Their certainty is
    # this / 256 x 255: above the contacts', since one face is fitted from dozens of columns, not one.
    use_faces: bool = True
    face_weight_q8: int = 1024
    # ...and, walls filling whole cells, every face lies on a grid line: the face's centroid puts the robot's
    # position across the face modulo one cell, again with no map. A wall not yet mapped then still localises, and
    # its first sighting lands in the right cell. The centroid's sd is face_offset_sigma_mm + range x permille/1024.
    use_face_offsets: bool = True
    face_offset_weight_q8: int = 256
    # 25 mm + 3 % of the range: a face line is fitted from dozens of columns (`tight-face-offsets`; 50 + 6 % before).
    face_offset_sigma_mm: int = 25
    face_offset_permille: int = 30
    face_offset_max_range_mm: int = 1000
    # Beyond the paper: learn this robot's step length. Each robot's steps are systematically a few per cent long
    # or short (the body: up to +-10 %); the motion model's noise covers it only by widening the cloud, and along a
    # straight walk the bias adds up to more than half a cell. After a walk of at least two steps forward or back,
    # the shift the evidence gave the estimate along the walk (until the next motion), over the walk's length
    # (at most 30 %), moves one scale of every translating step's mean by 1/step_gain_div of it, within
    # +-step_scale_max_permille. Walks that ended in a bump or a fall teach nothing.
    step_calibration: bool = True
    step_gain_div: int = 8
    step_scale_max_permille: int = 120
    # Teammate sightings (`teammate-sightings`; the app passes them only with the switch on): a robot seen in the
    # frame, matched by its paint to a teammate whose pose came over the radio, is a position cue from outside our
    # own map, which a robot slowly drifting with its map has no other way to get. Each sighting weighs the particles
    # by the miss between the detection and the teammate's reported pose seen from the particle: across (the chord
    # at the bearing residual) with sd sighting_sigma_mm + the teammate's spread + range x bearing_permille / 1024,
    # along with sd sighting_sigma_mm + its spread + range x range_permille / 1024. The vision ranges a robot to
    # its near side, sighting_radius_mm short of its centre. Certainty sighting_weight_q8 / 256 x 255: below a
    # contact's, since the teammate may have stepped since it sent its pose, and a lost teammate looks sure too.
    sighting_weight_q8: int = 96
    sighting_sigma_mm: int = 60
    sighting_bearing_permille: int = 110
    sighting_range_permille: int = 60
    sighting_radius_mm: int = 60
    profile: dict[str, StepModel] = field(default_factory=default_motion_profile)


@dataclass(frozen=True)
class Sighting:
    """A teammate in this frame: the detection's range (mm, to its near side) and bearing (bau), and the pose and
    cloud spread that teammate last reported (mm)."""

    range_mm: int
    bearing_bau: int
    mate_x_mm: int
    mate_y_mm: int
    mate_spread_mm: int


PARTICLES = 100  # the paper's particle count
MORE_PARTICLES = 300  # the default method's (phone_app.method `more-particles`): the ARM9 budget holds them


class ParticleFilter:
    def __init__(self, n: int, start_pose_mm_bau, seed: int, params: FilterParams | None = None,
                 start_sd_mm: int = 20, start_sd_bau: int = 182) -> None:
        if int(n) < 1:
            raise ValueError(f"ParticleFilter: need at least one particle, got {n}")
        self.params = params or FilterParams()
        if self.params.resampler not in ("select", "systematic"):
            raise ValueError(f"ParticleFilter: unknown resampler {self.params.resampler!r}")
        if self.params.weighting not in ("paper", "additive"):
            raise ValueError(f"ParticleFilter: unknown weighting {self.params.weighting!r}")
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
        self.step_scale_q10 = 1024  # this robot's step length over the model's (step_calibration), Q10
        self._walk: tuple[int, int, int, int, int] | None = None  # predicted (x, y), unit vector Q10, length

    # -- motion ---------------------------------------------------------------------------------------------------
    def predict(self, kind: str, steps: int = 1) -> int:
        """Move every particle by `steps` steps of `kind`; returns modelled cycles."""
        model = self.params.profile.get(kind)
        if model is None:
            raise ValueError(f"ParticleFilter.predict: unknown motion kind {kind!r}")
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"ParticleFilter.predict: steps must be >= 0, got {steps}")
        p = self.params
        if p.step_calibration:
            self._learn_step_scale()
        scale = self.step_scale_q10
        n = self.n
        for _ in range(steps):
            half_turn = (model.turn_bau + self.rng.normal(n, model.sd_turn_bau)) >> 1
            self.th = wrap_bau(self.th + half_turn)
            fwd = ((model.forward_mm * scale) >> 10) + self.rng.normal(n, model.sd_forward_mm)
            left = ((model.left_mm * scale) >> 10) + self.rng.normal(n, model.sd_left_mm)
            c, s = cos_q14(self.th), sin_q14(self.th)
            self.x = self.x + ((fwd * c - left * s) >> 14)
            self.y = self.y + ((fwd * s + left * c) >> 14)
            self.th = wrap_bau(self.th + half_turn)
        self.odometry.predict(kind, steps)
        if p.step_calibration and model.forward_mm and model.left_mm == 0 and steps >= 2:
            x1, y1, th1 = self.estimate()
            length = abs(model.forward_mm * scale >> 10) * steps
            sign = 1 if model.forward_mm > 0 else -1
            self._walk = (x1, y1, sign * (cos_q14(th1) >> 4), sign * (sin_q14(th1) >> 4), length)
        self.last_cycles = self.cost.predict(n, steps)
        return self.last_cycles

    def discard_walk(self) -> None:
        """The last walk was blocked (a bump) or cut short (a fall): what the evidence says about it is not the
        step length."""
        self._walk = None

    def _learn_step_scale(self) -> None:
        """The evidence since the last walk moved the estimate by this much along it: nudge the step scale."""
        walk, self._walk = self._walk, None
        if walk is None:
            return
        x0, y0, ux, uy, length = walk
        x1, y1, _ = self.estimate()
        along = ((x1 - x0) * ux + (y1 - y0) * uy) >> 10  # mm, + = the robot went farther than predicted
        p = self.params
        # one walk's shift is clipped to 30 % of it: a face read one grid line off moves the estimate a whole cell
        rel = max(-307, min(307, along * 1024 // max(1, length)))
        step = rel // p.step_gain_div
        limit = 1024 * p.step_scale_max_permille // 1000
        self.step_scale_q10 = max(1024 - limit, min(1024 + limit, self.step_scale_q10 + step))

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
    def update(self, result, recency_map, sightings=()) -> int:
        """Weight update from one frame; resamples when there was evidence. Returns modelled cycles.
        `sightings` (Sighting): teammates seen in this frame whose reported pose is trusted (the app chooses)."""
        p = self.params
        n = self.n
        rows, cols, cell = recency_map.rows, recency_map.cols, recency_map.cell_mm
        occ = recency_map.grid >= p.match_min_recency
        scores = []  # (n, k) match values 0..256 per observation
        certs = []  # (k,) certainties 1..255
        ray_cells = 0
        crossings = np.zeros(n, dtype=np.int64)
        marks = [d for d in result.detections if d.cls in ("wall", "gate")]
        if marks and occ.any():
            rng = np.array([d.range_mm for d in marks], dtype=np.int64)
            bear = np.array([d.bearing_bau for d in marks], dtype=np.int64)
            ang = self.th[:, None] + bear[None, :]
            ex = self.x[:, None] + ((rng[None, :] * cos_q14(ang)) >> 14)
            ey = self.y[:, None] + ((rng[None, :] * sin_q14(ang)) >> 14)
            d2 = _box_distance2(ex, ey, occ, cell)
            sigma = p.sigma_mm + ((rng * p.sigma_permille) >> 10)
            scores.append(_gauss_q8(d2, (sigma * sigma)[None, :]))
            certs.append(np.array([d.certainty for d in marks], dtype=np.int64))
        if p.use_border and result.border_rays:
            br = np.array(result.border_rays, dtype=np.int64)
            expected = _border_distance(self.x, self.y, self.th[:, None] + br[None, :, 0], cols * cell, rows * cell)
            miss = expected - br[None, :, 1]
            sigma = p.sigma_mm + ((br[:, 1] * p.sigma_permille) >> 10)
            scores.append(_gauss_q8(miss * miss, (sigma * sigma)[None, :]))
            certs.append(np.minimum(255, (br[:, 2] * p.border_weight_q8) >> 8))
        faces = result.faces
        if p.use_faces and faces:
            fa = np.array([f.angle_bau for f in faces], dtype=np.int64)
            fsd = np.array([f.sd_bau for f in faces], dtype=np.int64)
            res = quarter_turn_residual(self.th[:, None] + fa[None, :])
            scores.append(_gauss_q8(res * res, (fsd * fsd)[None, :]))
            certs.append(np.full(len(faces), 255 * p.face_weight_q8 >> 8, dtype=np.int64))
        # The position cue stands on its own (a switch of its own in phone_app.method): it needs the face's
        # direction from the particle's heading, not the heading cue's weight.
        near = [f for f in faces if f.range_mm <= p.face_offset_max_range_mm] if p.use_face_offsets else []
        if near:
            scores.append(self._face_offset_scores(near, cell))
            certs.append(np.full(len(near), 255 * p.face_offset_weight_q8 >> 8, dtype=np.int64))
        if sightings:
            lateral, along = self._sighting_scores(sightings)
            cert = np.full(len(sightings), 255 * p.sighting_weight_q8 >> 8, dtype=np.int64)
            scores += [lateral, along]
            certs += [cert, cert]
        if result.free_rays and occ.any():
            fr = np.array(result.free_rays, dtype=np.int64)
            found = _free_ray_crossings(self.x, self.y, self.th, fr, occ, cell, p.free_ray_step_mm)
            if found is None:  # particles or rays beyond what the padded grid and int32 hold
                found = _free_ray_crossings_general(self.x, self.y, self.th, fr, occ, cell, p.free_ray_step_mm)
            if found[1]:
                crossings, ray_cells = found
        n_obs = sum(len(c) for c in certs)
        cycles = self.cost.update(n, n_obs + len(result.free_rays), ray_cells // max(1, n) if ray_cells else 0)
        if n_obs or int(crossings.max(initial=0)):
            score = np.concatenate(scores, axis=1) if scores else np.zeros((n, 0), dtype=np.int64)
            cert = np.concatenate(certs) if certs else np.zeros(0, dtype=np.int64)
            if p.weighting == "paper":
                w = _product_update(self.w, score, cert, crossings, p)
            else:
                mean_w = WEIGHT_TOTAL // n
                evidence = (score * cert[None, :]).sum(axis=1) >> 8
                gain = (evidence * mean_w * p.gain_q8) >> 16
                keep_q8 = np.maximum(p.free_ray_floor_q8, 256 - crossings * p.free_ray_penalty_q8)
                w = ((((self.w * (256 - p.decay_q8)) >> 8) + gain) * keep_q8) >> 8
            self.w = _normalise(w)
            best = int(((score * cert[None, :]).sum(axis=1) >> 8).max()) if n_obs else 0
            self._track_health(best * 256 // max(1, n_obs))
            cycles += self._resample_if_needed()
            if p.recovery_permille:
                self._recover(rows * cell, cols * cell)
        self.last_cycles = cycles
        return cycles

    def _face_offset_scores(self, faces, cell: int) -> np.ndarray:
        """(n, k) match of each face's line to the nearest grid line across it, per particle (0..256)."""
        p = self.params
        fx = np.array([f.range_mm for f in faces], dtype=np.int64)[None, :]
        fy = np.array([f.lateral_mm for f in faces], dtype=np.int64)[None, :]
        fa = np.array([f.angle_bau for f in faces], dtype=np.int64)[None, :]
        ct, st = cos_q14(self.th)[:, None], sin_q14(self.th)[:, None]
        cx = self.x[:, None] + ((fx * ct - fy * st) >> 14)
        cy = self.y[:, None] + ((fx * st + fy * ct) >> 14)
        along_y = ((self.th[:, None] + fa + 8192) >> 14) & 1  # the face runs north-south: its line is x = k cell
        across = np.where(along_y == 1, cx, cy)
        half = cell >> 1
        res = (across + half) % cell - half
        sigma = p.face_offset_sigma_mm + ((fx * p.face_offset_permille) >> 10)
        return _gauss_q8(res * res, sigma * sigma)

    def _sighting_scores(self, sightings) -> tuple[np.ndarray, np.ndarray]:
        """(n, k) matches across and along each sighting (0..256), per particle: integers only. The distance to
        the teammate is the offset projected on its direction (no square root); the miss across is the chord
        2 d sin(residual / 2), which keeps growing past a quarter turn where d sin(residual) would fall back."""
        p = self.params
        rng = np.array([s.range_mm for s in sightings], dtype=np.int64)
        bear = np.array([s.bearing_bau for s in sightings], dtype=np.int64)
        mx = np.array([s.mate_x_mm for s in sightings], dtype=np.int64)[None, :]
        my = np.array([s.mate_y_mm for s in sightings], dtype=np.int64)[None, :]
        spread = np.array([s.mate_spread_mm for s in sightings], dtype=np.int64)
        dx, dy = mx - self.x[:, None], my - self.y[:, None]
        toward = atan2_bau(dy, dx)
        dist = (dx * cos_q14(toward) + dy * sin_q14(toward)) >> 14
        res = wrap_bau_signed(toward - self.th[:, None] - bear[None, :])
        chord = (dist * np.abs(sin_q14(res >> 1))) >> 13
        miss = dist - p.sighting_radius_mm - rng[None, :]
        across_sd = p.sighting_sigma_mm + spread + ((rng * p.sighting_bearing_permille) >> 10)
        along_sd = p.sighting_sigma_mm + spread + ((rng * p.sighting_range_permille) >> 10)
        return (_gauss_q8(chord * chord, (across_sd * across_sd)[None, :]),
                _gauss_q8(miss * miss, (along_sd * along_sd)[None, :]))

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
        self.th[idx] = self.rng.below(k, BAU_PER_TURN)
        self.recovered += k
        self._ema_fast = self._ema_slow

    def spread_mm(self) -> int:
        """Weighted position spread of the cloud (mm, ~ the larger sd): how sure the filter is."""
        x, y, _ = _weighted_pose(self.x, self.y, self.th, self.w)
        total = max(1, int(self.w.sum()))
        vx = int((((self.x - x) ** 2) * self.w).sum()) // total
        vy = int((((self.y - y) ** 2) * self.w).sum()) // total
        return int(isqrt_array([max(vx, vy)])[0])

    def heading_spread_bau(self) -> int:
        """Weighted heading spread (~ sd, bau) from the mean resultant length R: sd ~ sqrt(2 (1 - R))."""
        ws = self.w >> 6
        total = max(1, int(ws.sum()))
        sx = int((cos_q14(self.th) * ws).sum()) // total  # Q14
        sy = int((sin_q14(self.th) * ws).sum()) // total
        r_q14 = int(isqrt_array([sx * sx + sy * sy])[0])
        one_minus_r = max(0, (1 << 14) - r_q14)  # Q14
        sd_q14 = int(isqrt_array([2 * one_minus_r << 14])[0])  # Q14 radians
        return sd_q14 * 10430 >> 14  # 65536 / (2 pi) = 10430.4 bau per radian

    def confident(self, max_spread_mm: int = 100, max_heading_bau: int = 1092) -> bool:
        """Is the cloud tight enough (default 100 mm, 6 deg) to map from its estimate? Mapping from a rotated pose
        writes a rotated map the filter then locks onto: gating on the heading too kept every arena1 mission
        under 0.12 m mean error (docs/perception.md), at the cost of coverage."""
        return self.spread_mm() <= max_spread_mm and self.heading_spread_bau() <= max_heading_bau

    def cell_agreement_q8(self, detections, recency_map) -> np.ndarray:
        """For each detection, the weighted share (0..256) of particles that put its contact in the cell the
        estimate puts it in. The map is written from the estimate; where the cloud straddles a cell edge, a wrong
        cell is as likely as the right one, and a false landmark there is what costs map accuracy."""
        if not detections:
            return np.zeros(0, dtype=np.int64)
        rng = np.array([d.range_mm for d in detections], dtype=np.int64)
        bear = np.array([d.bearing_bau for d in detections], dtype=np.int64)
        ex_, ey_, eth = self.estimate()
        ang_e = eth + bear
        ce, se = cos_q14(ang_e), sin_q14(ang_e)
        re, ce_col = recency_map.face_cell(ex_ + ((rng * ce) >> 14), ey_ + ((rng * se) >> 14), ce, se)
        ang = self.th[:, None] + bear[None, :]
        c, s = cos_q14(ang), sin_q14(ang)
        r, col = recency_map.face_cell(self.x[:, None] + ((rng[None, :] * c) >> 14),
                                       self.y[:, None] + ((rng[None, :] * s) >> 14), c, s)
        same = (r == re[None, :]) & (col == ce_col[None, :])
        total = max(1, int(self.w.sum()))
        self.last_cycles = self.cost.update(self.n, len(detections), 0)
        return (((self.w[:, None] >> 4) * same).sum(axis=0) << 12) // max(1, total >> 4) >> 4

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


# exp(-x / 512) in Q8 for x = (d / sigma)^2 * 256, x in 0..4095: the Gaussian match, built once at import.
_GAUSS_Q8 = np.round(256 * np.exp(-np.arange(4096) / 512.0)).astype(np.int64)
# -log2 of (floor + (1 - floor) * g) in Q8 is computed through this table of log2(v / 256) * 256, v = 1..256.
_LOG2_Q8 = np.round(np.log2(np.maximum(np.arange(257), 1) / 256.0) * 256).astype(np.int64)
# 2^(-k / 256) in Q16 for k = 0..255.
_EXP2_NEG_Q16 = np.round((1 << 16) * 2.0 ** (-np.arange(256) / 256.0)).astype(np.int64)


def _gauss_q8(d2, sigma2):
    """256 * exp(-d^2 / (2 sigma^2)) by table; d2, sigma2 int arrays (broadcast)."""
    x = np.minimum((d2 << 8) // np.maximum(sigma2, 1), 4095)
    return _GAUSS_Q8[x]


# The 3 x 3 neighbourhood's row and column offsets, in `_box_distance2_general`'s loop order, for broadcasting.
_NEIGHBOUR_DR = np.repeat(np.arange(-1, 2, dtype=np.int64), 3)[:, None, None]
_NEIGHBOUR_DC = np.tile(np.arange(-1, 2, dtype=np.int64), 3)[:, None, None]


def _box_distance2(ex, ey, occ: np.ndarray, cell: int) -> np.ndarray:
    """Squared distance (mm^2) from each point to the nearest landmark cell in its 3x3 cell neighbourhood.

    The contact point lies on a landmark's face, so the distance to the cell's box (0 inside) is what matters.
    No landmark nearby gives cell^2 (one cell away: the Gaussian is then ~0 at the default sigma).
    `_box_distance2_general` with the nine neighbours as one more array axis: the same integers (a minimum does
    not depend on the order it is taken in) in a fifteenth of the numpy calls, which on a few hundred
    particles cost more than their arithmetic.
    """
    rows, cols = occ.shape
    r = ((rows - 1) - ey // cell)[None] + _NEIGHBOUR_DR  # (9, n, k)
    c = (ex // cell)[None] + _NEIGHBOUR_DC
    inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    hit = inside & occ[np.minimum(np.maximum(r, 0), rows - 1), np.minimum(np.maximum(c, 0), cols - 1)]
    x0 = c * cell
    y0 = (rows - 1 - r) * cell
    dx = np.maximum(0, np.maximum(x0 - ex, ex - (x0 + cell)))
    dy = np.maximum(0, np.maximum(y0 - ey, ey - (y0 + cell)))
    none = cell * cell
    return np.minimum(np.where(hit, dx * dx + dy * dy, none).min(axis=0), none)


def _box_distance2_general(ex, ey, occ: np.ndarray, cell: int) -> np.ndarray:
    """`_box_distance2` one neighbour at a time: the definition it is held to."""
    rows, cols = occ.shape
    r0 = (rows - 1) - ey // cell
    c0 = ex // cell
    best = np.full(ex.shape, cell * cell, dtype=np.int64)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            r = r0 + dr
            c = c0 + dc
            inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
            hit = inside & occ[np.minimum(np.maximum(r, 0), rows - 1), np.minimum(np.maximum(c, 0), cols - 1)]
            x0 = c * cell
            y0 = (rows - 1 - r) * cell
            dx = np.maximum(0, np.maximum(x0 - ex, ex - (x0 + cell)))
            dy = np.maximum(0, np.maximum(y0 - ey, ey - (y0 + cell)))
            best = np.where(hit, np.minimum(best, dx * dx + dy * dy), best)
    return best


def _free_ray_crossings_general(x, y, th, fr, occ: np.ndarray, cell: int, step: int) -> tuple[np.ndarray, int]:
    """(crossings, points): how many points of the free rays `fr` ((R, 2): bearing bau, range mm), taken every
    `step` mm out to each ray's range, fall on an occupied cell of `occ` in each particle's frame; and how many
    points there are per particle. The (n, R, K) form, K = the longest ray's points: the definition that
    `_free_ray_crossings` is held to."""
    rows, cols = occ.shape
    k = np.arange(1, int(fr[:, 1].max()) // step + 1, dtype=np.int64) * step  # (K,)
    if not k.size:
        return np.zeros(len(x), dtype=np.int64), 0
    ang = th[:, None] + fr[None, :, 0]  # (n, R)
    cs, sn = cos_q14(ang), sin_q14(ang)
    ex = x[:, None, None] + ((k[None, None, :] * cs[..., None]) >> 14)
    ey = y[:, None, None] + ((k[None, None, :] * sn[..., None]) >> 14)
    valid = k[None, None, :] <= fr[None, :, 1, None]
    r = (rows - 1) - ey // cell
    c = ex // cell
    inside = valid & (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    crossed = inside & occ[np.minimum(np.maximum(r, 0), rows - 1), np.minimum(np.maximum(c, 0), cols - 1)]
    return crossed.sum(axis=(1, 2)).astype(np.int64), int(valid.sum())


_INT32_MAX = (1 << 31) - 1
_PAD_MAX_CELLS = 64  # a margin wider than this (particles far off the grid): the general form instead


def _free_ray_crossings(x, y, th, fr, occ: np.ndarray, cell: int, step: int) -> tuple[np.ndarray, int] | None:
    """`_free_ray_crossings_general` in less work (7 times faster on a mission's frames, 300 particles): only the
    points a ray has (no (n, R, K) box and validity mask), looked up by one flat index into the grid padded with
    free cells wide enough for every point (no inside test, no clamps), in int32 (every value bounded below).
    The same integers by the same floor shifts and divisions; None when a bound does not hold (the caller then
    takes the general form)."""
    rows, cols = occ.shape
    counts = fr[:, 1] // step
    counts[counts < 0] = 0  # a negative range has no points, as `k <= range` says
    points = int(counts.sum())
    if not points:
        return np.zeros(len(x), dtype=np.int64), 0
    ends = np.cumsum(counts)
    ray = np.repeat(np.arange(len(fr)), counts)  # (V,): each point's ray
    k = (np.arange(1, points + 1) - np.repeat(ends - counts, counts)) * step  # (V,): its distance, step..range
    reach = int(k.max())
    x_lo, x_hi, y_lo, y_hi = int(x.min()), int(x.max()), int(y.min()), int(y.max())
    # |k * cos| <= reach << 14 and every coordinate within int32; the products' shifts then never overflow
    if (reach << 14) > _INT32_MAX or max(-x_lo, x_hi, -y_lo, y_hi) + reach + cell > _INT32_MAX:
        return None
    # The points lie within `reach` mm of their particle, so their cells within these bounds.
    c_lo, c_hi = (x_lo - reach) // cell, (x_hi + reach) // cell
    r_lo, r_hi = (rows - 1) - (y_hi + reach) // cell, (rows - 1) - (y_lo - reach) // cell
    m = max(0, -c_lo, c_hi - cols + 1, -r_lo, r_hi - rows + 1)
    if m > _PAD_MAX_CELLS:
        return None
    width = cols + 2 * m
    padded = np.zeros((rows + 2 * m, width), dtype=bool)
    padded[m:m + rows, m:m + cols] = occ
    ang = th[:, None] + fr[None, :, 0]  # (n, R)
    k32 = k.astype(np.int32)
    # In place on two (n, V) buffers: a fresh array per operation costs more than the arithmetic (new pages).
    ex = cos_q14(ang).astype(np.int32)[:, ray]  # (n, V)
    ex *= k32
    ex >>= 14
    ex += x.astype(np.int32)[:, None]
    ex //= cell  # the column c
    ey = sin_q14(ang).astype(np.int32)[:, ray]
    ey *= k32
    ey >>= 14
    ey += y.astype(np.int32)[:, None]
    ey //= cell
    np.subtract(rows - 1 + m, ey, out=ey)  # the row r, moved by the margin m
    ey *= width
    ey += ex
    ey += m  # the flat index of row r + m, column c + m of `padded`
    return np.count_nonzero(padded.ravel().take(ey), axis=1).astype(np.int64), points


def _product_update(w, score, cert, crossings, p) -> np.ndarray:
    """w * prod_k (floor + (1 - floor) g_k)^(temper * cert_k) in the log2 domain, integers only."""
    lik = p.floor_q8 + ((score * (256 - p.floor_q8)) >> 8)  # 1..256
    logl = (_LOG2_Q8[np.minimum(np.maximum(lik, 1), 256)] * cert[None, :]) >> 8  # <= 0, Q8 log2 units
    total = logl.sum(axis=1) - crossings * p.free_ray_penalty_q8 * 2
    total = (total * p.temper_q8) >> 8
    e = np.minimum(total.max() - total, 32 * 256 - 1)
    factor = _EXP2_NEG_Q16[e & 255] >> (e >> 8)
    return (w * factor) >> 16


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
