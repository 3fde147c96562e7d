"""A humanoid body in the arena, moved by what its servos actually did.

The controller never tells the world "I walked": the body watches the servo shafts every tick, recognises completed
steps (world.gait) and only then moves, with paper-like noise. That is what makes dead reckoning from the commands
wrong in the same ways it is on the real robot: steps are longer or shorter, headings drift, a blocked robot keeps
walking on the spot, and a robot that fell does not move until it stands up again. docs/body.md has the numbers.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from world.arena import GATE as _GATE
from world.arena import WALL as _WALL
from world.gait import DEG_PER_UNIT, SIGN, GetupDetector, StepDetector

BODY_RADIUS_M = 0.09          # footprint of a Bioloid humanoid (about 18 cm across its arms and feet)
CAMERA_HEIGHT_M = 0.32        # phone camera above the floor when standing straight
LEG_SEGMENT_M = 0.08          # thigh and shank
CRAWL_CAMERA_HEIGHT_M = 0.18  # on knees and forearms
FALLEN_CAMERA_HEIGHT_M = 0.08
FALLEN_PITCH_RAD = math.radians(80.0)
SWAY_LEVER_M = 0.30           # ankle to camera: turns torso tilt into head motion for the accelerometer
_RAD_PER_UNIT = math.radians(DEG_PER_UNIT)
_TICK_S = 0.008
_ACCEL_SPAN = 8  # ticks: second differences over 64 ms; the soles and servo compliance smooth faster jerks
_TORSO_MEMO_SIZE = 64  # memoised upright torso poses per body (the accelerometer span is 17 ticks)


@dataclass(frozen=True)
class NoiseProfile:
    """How far a recognised step really moves the body (defaults: the paper-like profile of docs/body.md)."""

    step_m: float = 0.05                  # forward / back step, mean
    step_sigma_frac: float = 0.30         # ... its standard deviation as a fraction of the mean
    bias_max_frac: float = 0.10           # per-robot systematic step-length bias, uniform in +-this
    heading_drift_sigma_deg: float = 3.0  # heading change per translating step
    side_step_m: float = 0.03
    side_step_sigma_m: float = 0.01
    turn_deg: float = 15.0
    turn_sigma_deg: float = 4.0
    crawl_step_m: float = 0.02
    crawl_sigma_m: float = 0.01
    stumble_prob: float = 0.0005          # chance that any completed step ends in a fall
    collisions_to_fall: int = 4           # consecutive blocked steps that push the robot over
    contact_torque_nm: float = 1.8        # hips and ankles (knees 3/4): over an AX-12A's 1.5 N*m stall torque
    contact_hold_us: int = 600_000        # the push lasts this long after a blocked step (a step is 0.4 s)


PAPER_NOISE = NoiseProfile()
NO_NOISE = NoiseProfile(step_sigma_frac=0.0, bias_max_frac=0.0, heading_drift_sigma_deg=0.0, side_step_sigma_m=0.0,
                        turn_sigma_deg=0.0, crawl_sigma_m=0.0, stumble_prob=0.0)


@dataclass(frozen=True)
class StepEvent:
    """One completed step (or "fall" / "getup"); dx, dy, dtheta is the true motion in the world frame."""

    kind: str
    t_us: int
    dx: float
    dy: float
    dtheta: float
    collided: bool


@dataclass
class BodyCounters:
    steps: int = 0
    blocked_steps: int = 0
    falls_from_collisions: int = 0
    stumbles: int = 0
    getups: int = 0
    pushes_released_by_yield: int = 0
    pushes_released_by_stop: int = 0


# Leg joints that push back when a step is blocked, with the share of the contact torque each one feels.
_SAGITTAL = {11: 1.0, 12: 1.0, 13: 0.75, 14: 0.75, 15: 1.0, 16: 1.0}
_FRONTAL = {9: 1.0, 10: 1.0}
# Both pushed joints giving way at least this fast for this long: the servos are limp (torque off). A powered servo
# gives its compliance slope (~30 units) in 3 ticks, then creeps at ~1.3 units per tick while stalled.
YIELD_UNITS_PER_TICK = 4
YIELD_TICKS = 8
# Every joint the obstacle does not load standing still this long: the motion was halted (a walking page never
# holds all of them still for more than its 7-tick settle frame).
STILL_TICKS = 12
_ZERO_TORQUES = {sid: 0.0 for sid in range(1, 19)}
_TRANSLATIONS = {"forward": 0.0, "back": math.pi, "side_left": math.pi / 2, "side_right": -math.pi / 2,
                 "crawl": 0.0}


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Body:
    """One robot's body: true pose, step recognition, noise, collisions, falls, camera and accelerometer."""

    def __init__(self, name: str, arena, pose: tuple[float, float, float], rng: np.random.Generator | int,
                 noise: NoiseProfile = PAPER_NOISE) -> None:
        if not isinstance(rng, (np.random.Generator, int)):
            raise TypeError(f"body {name!r}: rng must be a numpy Generator or an int seed, not {type(rng).__name__}")
        self.name = name
        self.arena = arena
        self.noise = noise
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.x, self.y, self.theta = float(pose[0]), float(pose[1]), _wrap(float(pose[2]))
        self.step_bias = float(self.rng.uniform(-noise.bias_max_frac, noise.bias_max_frac))
        self.fallen = False
        self.face_down = False
        self.counters = BodyCounters()
        self.detector = StepDetector()
        self._getup: GetupDetector | None = None
        self._torques = _ZERO_TORQUES
        self._torque_until = 0
        self._yield_pair = (11, 12)
        self._yield_ticks = 0
        self._witnesses: tuple[int, ...] = ()
        self._still_ticks = 0
        self._blocked_run = 0
        self._history: deque[tuple[int, ...]] = deque(maxlen=_ACCEL_SPAN * 2 + 1)
        # Each history entry's upright torso once asked for (None until then), in step with `_history`: the
        # accelerometer asks for an entry as the newest, the middle and the oldest of its span, and the joint
        # tuple's hash (19 ints, never cached by a tuple) was then taken for the memo below at each of them.
        self._uprights: deque[tuple[float, float, float, float] | None] = deque(maxlen=_ACCEL_SPAN * 2 + 1)
        self._t_us = 0
        # Upright torso geometry per joint tuple: the accelerometer asks for three history entries every 10 ms,
        # and a standing robot's entries repeat, so most of them were already worked out.
        self._torso_memo: dict[tuple[int, ...], tuple[float, float, float, float]] = {}

    # -- state ---------------------------------------------------------------------------------------------------
    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.theta)

    def joint_torques(self) -> dict[int, float]:
        """External torque on each servo (N*m, signed along the servo's position axis) from what the body pushes."""
        return dict(self._torques)

    @property
    def pushed(self) -> bool:
        """Something pushes on the joints (a contact's torques are held): False means `joint_torques()` is all
        0.0, so a caller can hand the servos zeros without the mapping (every tick of a robot walking free)."""
        return self._torques is not _ZERO_TORQUES

    # -- the tick ------------------------------------------------------------------------------------------------
    def update(self, t_us: int, joints: Sequence[int], others: Sequence[tuple[float, float]] = ()) -> list[StepEvent]:
        """Present positions of this tick (index = servo id) -> the steps that completed now (usually none)."""
        if len(joints) < 19:
            raise ValueError(f"body {self.name!r}: joints must be indexed by servo id 1..18, got {len(joints)} values")
        self._t_us = t_us
        if self._torque_until:
            self._contact_tick(t_us, joints)
        self._history.append(tuple(joints))
        self._uprights.append(None)
        kind = self.detector.feed(t_us, joints)
        if self.fallen:
            if self._getup is not None and self._getup.feed(t_us, joints):
                self.fallen = False
                self._getup = None
                self.counters.getups += 1
                return [StepEvent("getup", t_us, 0.0, 0.0, 0.0, False)]
            return []
        if kind is None:
            return []
        return self._step(kind, t_us, others)

    def _step(self, kind: str, t_us: int, others: Sequence[tuple[float, float]]) -> list[StepEvent]:
        n = self.noise
        rng = self.rng
        # A fixed number of draws per step, whatever happens, so one collision does not reshuffle the future.
        size_noise, heading_noise, stumble = rng.standard_normal(), rng.standard_normal(), rng.random()
        self.counters.steps += 1
        dtheta = 0.0
        length = 0.0
        if kind in ("turn_left", "turn_right"):
            sign = 1.0 if kind == "turn_left" else -1.0
            dtheta = sign * math.radians(n.turn_deg) + math.radians(n.turn_sigma_deg) * size_noise
        else:
            dtheta = math.radians(n.heading_drift_sigma_deg) * heading_noise
            if kind in ("forward", "back"):
                length = n.step_m * (1.0 + self.step_bias) + n.step_sigma_frac * n.step_m * size_noise
            elif kind == "crawl":
                length = n.crawl_step_m * (1.0 + self.step_bias) + n.crawl_sigma_m * size_noise
            else:
                length = n.side_step_m * (1.0 + self.step_bias) + n.side_step_sigma_m * size_noise
            length = max(0.0, length)
        collided = False
        dx = dy = 0.0
        if length > 0.0:
            heading = self.theta + dtheta / 2.0 + _TRANSLATIONS[kind]
            want_x, want_y = length * math.cos(heading), length * math.sin(heading)
            fraction = self._free_fraction(want_x, want_y, others)
            collided = fraction < 1.0
            dx, dy = want_x * fraction, want_y * fraction
        self.x += dx
        self.y += dy
        self.theta = _wrap(self.theta + dtheta)
        events = [StepEvent(kind, t_us, dx, dy, dtheta, collided)]
        if collided:
            self.counters.blocked_steps += 1
            self._blocked_run += 1
            self._push_back(kind, t_us)
        elif length > 0.0:  # a free step: nothing pushes back any more
            self._blocked_run = 0
            self._release()
        if collided and self._blocked_run >= n.collisions_to_fall:
            self.counters.falls_from_collisions += 1
            events.append(self._fall(t_us, face_down=kind != "back"))
        elif stumble < n.stumble_prob:
            self.counters.stumbles += 1
            events.append(self._fall(t_us, face_down=stumble < n.stumble_prob / 2.0))
        return events

    def _push_back(self, kind: str, t_us: int) -> None:
        """The obstacle resists the step: torque on the joints that were driving it, against their motion.

        The push is the same way in the world for both legs, so it cancels out of the step signature (which reads
        left-right differences and sums chosen for that): a blocked robot that keeps walking takes no phantom steps.
        """
        n = self.noise
        torques = dict(_ZERO_TORQUES)
        if kind in ("side_left", "side_right"):
            # pushed back toward the side it came from: one hip abducts, the other adducts (anatomically opposite)
            toward_right = 1.0 if kind == "side_left" else -1.0
            anatomical = {9: toward_right, 10: -toward_right}
            shares = _FRONTAL
        else:
            # pushed back against the direction of travel: both hips, knees and ankles toward extension (forward)
            against = 1.0 if kind == "back" else -1.0
            anatomical = dict.fromkeys(_SAGITTAL, against)
            shares = _SAGITTAL
        for sid, direction in anatomical.items():
            torques[sid] = direction * SIGN[sid] * shares[sid] * n.contact_torque_nm
        self._torques = torques
        self._torque_until = t_us + n.contact_hold_us
        self._yield_pair = (9, 10) if kind in ("side_left", "side_right") else (11, 12)
        self._witnesses = tuple(sid for sid in range(1, 19) if sid not in torques or torques[sid] == 0.0)
        self._still_ticks = 0

    def _contact_tick(self, t_us: int, joints: Sequence[int]) -> None:
        """Keep pushing back only while the robot is still pushing: walking on, powered, into the obstacle.

        A wall only resists. When the legs stop driving (the controller halted the motion: every joint the wall
        does not load is still) or give way (torque off: both pushed joints back-driven), the push ends.
        """
        if t_us >= self._torque_until:
            self._release()
            return
        if not self._history:
            return
        prev = self._history[-1]
        a, b = self._yield_pair
        da, db = joints[a] - prev[a], joints[b] - prev[b]
        if da * self._torques[a] > 0 and db * self._torques[b] > 0 and \
                abs(da) >= YIELD_UNITS_PER_TICK and abs(db) >= YIELD_UNITS_PER_TICK:
            self._yield_ticks += 1
            if self._yield_ticks >= YIELD_TICKS:
                self.counters.pushes_released_by_yield += 1
                self._release()
                return
        else:
            self._yield_ticks = 0
        moved = 0
        for sid in self._witnesses:
            moved += abs(joints[sid] - prev[sid])
        if moved <= 1:
            self._still_ticks += 1
            if self._still_ticks >= STILL_TICKS:
                self.counters.pushes_released_by_stop += 1
                self._release()
        else:
            self._still_ticks = 0

    def _release(self) -> None:
        self._torques = _ZERO_TORQUES
        self._torque_until = 0
        self._yield_ticks = 0

    def _fall(self, t_us: int, face_down: bool) -> StepEvent:
        self.fallen = True
        self.face_down = face_down
        self._getup = GetupDetector(face_down)
        self._blocked_run = 0
        self._release()
        return StepEvent("fall", t_us, 0.0, 0.0, 0.0, False)

    def knock_over(self, t_us: int, face_down: bool) -> StepEvent:
        """Make the robot fall now (scenario scripts, tests); only the matching getup motion recovers it."""
        return self._fall(t_us, face_down)

    # -- collisions ----------------------------------------------------------------------------------------------
    def _free_fraction(self, dx: float, dy: float, others: Sequence[tuple[float, float]]) -> float:
        """Largest share of the wanted displacement that does not push further into any obstacle."""
        if not self._blocked(self.x + dx, self.y + dy, others):
            return 1.0
        lo, hi = 0.0, 1.0
        for _ in range(6):
            mid = (lo + hi) / 2.0
            if self._blocked(self.x + dx * mid, self.y + dy * mid, others):
                hi = mid
            else:
                lo = mid
        return lo

    def _blocked(self, x: float, y: float, others: Sequence[tuple[float, float]]) -> bool:
        """Does moving the centre to (x, y) penetrate an obstacle deeper than it already is? (moving out is free)"""
        r = BODY_RADIUS_M
        arena = self.arena
        ox, oy = self.x, self.y
        width, height = arena.cols * arena.cell_m, arena.rows * arena.cell_m
        for new, old in ((x, ox), (width - x, width - ox), (y, oy), (height - y, height - oy)):
            if new < r and new < old:
                return True
        for px, py in others:
            d_new = math.hypot(x - px, y - py)
            if d_new < 2.0 * r and d_new < math.hypot(ox - px, oy - py):
                return True
        cell = arena.cell_m
        grid = arena.grid
        rows, cols = arena.rows, arena.cols
        passable_gate = self.detector.low
        c_lo = max(0, int(min(x, ox) // cell) - 1)
        c_hi = min(cols - 1, int(max(x, ox) // cell) + 1)
        r_top = max(0, rows - 1 - int(max(y, oy) // cell) - 1)
        r_bot = min(rows - 1, rows - 1 - int(min(y, oy) // cell) + 1)
        for row in range(r_top, r_bot + 1):
            y0 = (rows - row - 1) * cell
            for col in range(c_lo, c_hi + 1):
                code = grid[row, col]
                if code != _WALL and not (code == _GATE and not passable_gate):
                    continue
                x0 = col * cell
                d_new = _rect_distance(x, y, x0, y0, cell)
                if d_new < r and d_new < _rect_distance(ox, oy, x0, y0, cell):
                    return True
        return False

    # -- sensors -------------------------------------------------------------------------------------------------
    def camera_pose(self) -> tuple[float, float, float, float, float, float]:
        """(x, y, z, yaw, pitch, roll) of the phone camera: body pose plus the torso's sway from the servo angles.

        pitch > 0 is nose down, roll > 0 leans to the right (right-hand rule, x forward, y left, z up). The camera's
        own 20-degree mounting pitch belongs to the camera model, not to this pose.
        """
        if not self._history:
            return (self.x, self.y, CAMERA_HEIGHT_M, self.theta, 0.0, 0.0)
        z, yaw_off, pitch, roll = self._torso_at(-1)
        return (self.x, self.y, z, _wrap(self.theta + yaw_off), pitch, roll)

    def camera_rate(self) -> float:
        """How fast the camera is turning now (rad/s, pitch, roll and yaw sway together, between the last two ticks).

        Motion blur scales with it: rate x exposure x focal length in pixels. Standing still it is exactly 0.
        """
        hist = self._history
        if len(hist) < 2 or self.fallen:
            return 0.0
        _, y1, p1, r1 = self._torso_at(-1)
        _, y0, p0, r0 = self._torso_at(-2)
        return math.sqrt((y1 - y0) ** 2 + (p1 - p0) ** 2 + (r1 - r0) ** 2) / _TICK_S

    @property
    def stepping(self) -> bool:
        """Standing on one foot mid-step, where the real phone's frames were badly blurred."""
        return self.detector.in_step

    def _torso_at(self, i: int) -> tuple[float, float, float, float]:
        """`_torso(self._history[i])`: upright, the entry's torso is kept with it (a pure function of its joints:
        `_upright_torso`), so each entry is looked up once however often the accelerometer asks for it."""
        if self.fallen:
            return self._torso(self._history[i])
        uprights = self._uprights
        got = uprights[i]
        if got is None:
            got = uprights[i] = self._torso(self._history[i])
        return got

    def _torso(self, j: Sequence[int]) -> tuple[float, float, float, float]:
        """Camera height, yaw offset, pitch and roll of the torso for one set of joint positions."""
        if self.fallen:
            return (FALLEN_CAMERA_HEIGHT_M, 0.0, FALLEN_PITCH_RAD if self.face_down else -FALLEN_PITCH_RAD, 0.0)
        memo = self._torso_memo
        key = j if isinstance(j, tuple) else tuple(j)
        got = memo.get(key)
        if got is None:
            if len(memo) >= _TORSO_MEMO_SIZE:
                memo.clear()
            got = memo[key] = self._upright_torso(key)
        return got

    @staticmethod
    def _upright_torso(j: tuple[int, ...]) -> tuple[float, float, float, float]:
        k = _RAD_PER_UNIT
        hip_r, hip_l = (j[11] - 512) * k, (512 - j[12]) * k
        knee_r, knee_l = (j[13] - 512) * k, (512 - j[14]) * k
        ankle_r, ankle_l = (j[15] - 512) * k, (512 - j[16]) * k
        # torso pitch over a flat foot = dorsiflexion - knee + hip, averaged over both legs
        pitch = ((ankle_r - knee_r + hip_r) + (ankle_l - knee_l + hip_l)) / 2.0
        # lean to the left over the feet (ankle rolls) is a negative roll
        roll = -((j[17] - 512) + (512 - j[18])) * k / 2.0
        # the pelvis yaw twists the torso by half its angle relative to the feet; the waist adds its own
        yaw_off = ((j[8] - 512) / 2.0 + (j[7] - 512)) * k
        if knee_r >= 1.396 and knee_l >= 1.396:  # both knees past 80 degrees: on the knees
            z = CRAWL_CAMERA_HEIGHT_M
        else:
            # the straighter leg carries the weight: hip height from its shank and thigh angles
            knee, ankle = (knee_r, ankle_r) if knee_r <= knee_l else (knee_l, ankle_l)
            leg = LEG_SEGMENT_M * (math.cos(ankle) + math.cos(ankle - knee))
            z = CAMERA_HEIGHT_M - 2.0 * LEG_SEGMENT_M + leg
        return (z, yaw_off, pitch, roll)

    def accel_g(self) -> tuple[float, float, float]:
        """Specific force at the phone in g, body axes (x forward, y left, z up): gravity plus the gait's motion.

        At rest upright this reads (0, 0, 1); lying face down about (-1, 0, 0). The gait part is the second
        difference of the head position over 64 ms spans of the servo history, so standing still adds nothing. The
        sensor model (range, 18 mg digits, 100 Hz) is the perception side's.
        """
        hist = self._history
        if not hist:
            return (0.0, 0.0, 1.0)
        z2, _, pitch, roll = self._torso_at(-1)
        cos_pitch = math.cos(pitch)  # the same double each time it is asked for
        gx = -math.sin(pitch)
        gy = math.sin(roll) * cos_pitch
        gz = math.cos(roll) * cos_pitch
        if len(hist) < 2 * _ACCEL_SPAN + 1 or self.fallen:
            return (gx, gy, gz)
        z1, _, p1, r1 = self._torso_at(-1 - _ACCEL_SPAN)
        z0, _, p0, r0 = self._torso_at(0)
        span2 = (_ACCEL_SPAN * _TICK_S) ** 2 * 9.80665
        lever = SWAY_LEVER_M
        ax = lever * (pitch - 2.0 * p1 + p0) / span2
        ay = -lever * (roll - 2.0 * r1 + r0) / span2  # leaning right moves the head toward -y
        az = (z2 - 2.0 * z1 + z0) / span2
        return (gx + ax, gy + ay, gz + az)


def _rect_distance(px: float, py: float, x0: float, y0: float, size: float) -> float:
    """Distance from a point to a square cell [x0, x0+size] x [y0, y0+size] (0 inside)."""
    dx = max(x0 - px, 0.0, px - (x0 + size))
    dy = max(y0 - py, 0.0, py - (y0 + size))
    return math.hypot(dx, dy)
