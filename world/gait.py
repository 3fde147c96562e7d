"""The gait signature: how completed steps are read off the servo shafts.

The body moves only by what the servos actually did, so there must be one agreed description of what a step looks
like in joint space. This module is that description. `motions/generate.py` authors the project's pages from the
same joint conventions and nominal amplitudes, and `StepDetector` recognises them; keeping both sides on these
constants is what lets a page edit and the detector stay in step (docs/body.md explains the signature).

Everything the detector looks at per tick is a handful of integer sums of present positions (it runs 37 500 times
per robot per five-minute run).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

from firmware_emu.control_table import DEG_PER_UNIT

CENTRE = 512


def units(deg: float) -> int:
    """Degrees of joint angle -> AX-12A position units (rounded)."""
    return round(deg / DEG_PER_UNIT)


# Anatomical sign of each servo: anatomical angle (units) = SIGN[id] * (position - 512). Right and left servos are
# mounted mirrored, as on a Bioloid, so the same anatomical motion turns them opposite ways. Anatomical positive:
# shoulder/hip pitch = flexion (limb forward), shoulder/hip roll = abduction (limb outward), elbow/knee = flexion,
# ankle pitch = dorsiflexion (toes up), ankle roll = body leans to its left over the foot, waist/pelvis yaw = CCW.
SIGN: dict[int, int] = {
    1: +1, 2: -1,    # shoulder pitch R, L
    3: +1, 4: -1,    # shoulder roll R, L
    5: +1, 6: -1,    # elbow R, L
    7: +1, 8: +1,    # waist yaw, pelvis yaw
    9: +1, 10: -1,   # hip roll R, L
    11: +1, 12: -1,  # hip pitch R, L
    13: +1, 14: -1,  # knee R, L
    15: +1, 16: -1,  # ankle pitch R, L
    17: +1, 18: -1,  # ankle roll R, L
}  # fmt: skip


def anatomical(joints: Sequence[int], servo_id: int) -> int:
    """Anatomical angle of one joint in position units (see SIGN)."""
    return SIGN[servo_id] * (joints[servo_id] - CENTRE)


@dataclass(frozen=True)
class GaitNominal:
    """Amplitudes the project's pages are authored with (degrees per joint)."""

    crouch_hip_deg: float = 20.0   # walk-ready: hips and knees bent, feet flat
    crouch_knee_deg: float = 40.0
    lean_deg: float = 8.0          # each ankle roll while standing on one foot
    lift_deg: float = 20.0         # extra knee flexion of the swing leg
    split_deg: float = 8.0         # each hip pitch away from the crouch when the legs are split
    width_deg: float = 12.0        # hip roll of the foot that opens a side step
    yaw_deg: float = 20.0          # pelvis yaw of a turning step
    pitch_sway_deg: float = 3.0    # torso pitch forward while on one foot (camera sway)
    crawl_hip_deg: float = 60.0
    crawl_knee_deg: float = 100.0
    crawl_split_deg: float = 12.0  # each hip pitch away from crawl_hip when a knee moves forward


NOMINAL = GaitNominal()


@dataclass(frozen=True)
class GaitSignature:
    """Detector thresholds, in position units and microseconds (derived from NOMINAL, with margins for lag)."""

    lean_on: int = 36            # |ankle roll R + L| that starts a one-foot phase (nominal 2*8 deg = 55)
    lean_off: int = 14           # ... and ends it
    ankle_min: int = 9           # each ankle must take part in the lean (a single rolled ankle is not a weight shift)
    lift_on: int = 40            # swing knee - support knee (nominal 20 deg = 69)
    lift_hold_us: int = 40_000
    stride_on: int = 75          # change of (swing hip - support hip) pitch (nominal 2*2*8 deg = 110)
    stride_quiet: int = 26
    width_on: int = 28           # change of hip roll R + L (nominal 12 deg = 41)
    width_quiet: int = 10
    yaw_on: int = 46             # change of pelvis yaw (nominal 20 deg = 69)
    yaw_quiet: int = 16
    excursion_min_us: int = 160_000
    excursion_max_us: int = 1_500_000
    arm_us: int = 48_000         # weight centred and calm this long before a step can start
    max_rate: int = 30           # units per tick of any signal; an AX-12A moves <= ~10 units per 8 ms
    crawl_knee: int = 273        # both knees flexed >= 80 deg: low (crawling) posture
    crawl_split_on: int = 50     # |hip R - hip L| beyond this marks which knee is forward (nominal 2*12 deg = 83)
    crawl_min_us: int = 800_000  # a crawl step takes 1.6 s; anything much faster is not one
    push_on: int = 239           # getup: both shoulders flexed (front) or extended (back) >= 70 deg
    push_hold_us: int = 100_000
    squat_knee: int = 273        # getup: then both knees >= 80 deg
    stand_knee: int = 52         # getup: then both knees and hips within 15 deg of straight, held
    stand_hold_us: int = 100_000


SIGNATURE = GaitSignature()

WALK_KINDS = ("forward", "back", "turn_left", "turn_right", "side_left", "side_right")
STEP_KINDS = (*WALK_KINDS, "crawl")

_UNARMED, _ARMED, _EXCURSION = 0, 1, 2


@dataclass
class DetectorCounters:
    """Why candidate motions were not counted as steps (named after the failure)."""

    implausible_rate: int = 0
    one_ankle_lean: int = 0
    excursion_duration: int = 0
    no_foot_lift: int = 0
    no_signature: int = 0
    ambiguous_turn: int = 0
    crawl_too_fast: int = 0


class StepDetector:
    """Recognises completed steps from servo present positions, one tick at a time.

    A walking step is one one-foot phase: the weight shifts onto one foot (both ankle rolls lean the same way), the
    other foot lifts (its knee bends more), moves, lands, and the weight returns to the centre. What moved during
    that phase names the step: the swing hip's pitch relative to the support hip (forward/back), the stance width
    (side steps), or the pelvis yaw (turns); exactly one of them must change. A crawl step is a swap of which knee
    is forward while both knees are deeply bent. Anything moving faster than a servo can, or a lean without a lift,
    counts as nothing.
    """

    __slots__ = ("sig", "counters", "_prev", "_state", "_calm_since", "_side", "_start", "_lift_since", "_lifted",
                 "_crawl_side", "_crawl_t", "low")

    def __init__(self, sig: GaitSignature = SIGNATURE) -> None:
        self.sig = sig
        self.counters = DetectorCounters()
        self._prev: tuple[int, int, int, int] | None = None
        self._state = _UNARMED
        self._calm_since: int | None = None
        self._side = 0
        self._start = (0, 0, 0, 0)
        self._lift_since: int | None = None
        self._lifted = False
        self._crawl_side = 0
        self._crawl_t = 0
        self.low = False  # both knees deeply bent: the body is crawling height (passes under gates)

    @property
    def in_step(self) -> bool:
        """In a one-foot phase now."""
        return self._state == _EXCURSION

    def feed(self, t_us: int, j: Sequence[int]) -> str | None:
        """One tick of present positions (index = servo id) -> the kind of step completed at this tick, or None."""
        sig = self.sig
        lean = j[17] - j[18]
        p = j[11] + j[12] - 1024
        w = j[9] - j[10]
        yaw = j[8] - CENTRE
        kr = j[13] - CENTRE
        kl = CENTRE - j[14]
        prev = self._prev
        self._prev = (lean, p, w, yaw)
        self.low = low = kr >= sig.crawl_knee and kl >= sig.crawl_knee
        if prev is not None:
            v = sig.max_rate
            # abs(d) > v for each change, as comparisons (ints: four calls fewer a tick)
            d0, d1, d2, d3 = lean - prev[0], p - prev[1], w - prev[2], yaw - prev[3]
            if d0 > v or -d0 > v or d1 > v or -d1 > v or d2 > v or -d2 > v or d3 > v or -d3 > v:
                if self._state == _EXCURSION or self._crawl_side:
                    self.counters.implausible_rate += 1
                self._state = _UNARMED
                self._calm_since = None
                self._crawl_side = 0
                return None
        if low:
            self._state = _UNARMED
            self._calm_since = None
            return self._crawl(t_us, p)
        self._crawl_side = 0
        state = self._state
        if state == _EXCURSION:
            side = self._side
            if side * lean > sig.lean_off:
                lift = (kr - kl) if side > 0 else (kl - kr)
                if lift >= sig.lift_on:
                    if self._lift_since is None:
                        self._lift_since = t_us
                    elif t_us - self._lift_since >= sig.lift_hold_us:
                        self._lifted = True
                else:
                    self._lift_since = None
                return None
            self._state = _ARMED
            return self._classify(t_us, p, w, yaw)
        if state == _UNARMED:
            if abs(lean) <= sig.lean_off:
                if self._calm_since is None:
                    self._calm_since = t_us
                elif t_us - self._calm_since >= sig.arm_us:
                    self._state = _ARMED
            else:
                self._calm_since = None
            return None
        if abs(lean) >= sig.lean_on:
            side = 1 if lean > 0 else -1
            if side * (j[17] - CENTRE) < sig.ankle_min or side * (CENTRE - j[18]) < sig.ankle_min:
                self.counters.one_ankle_lean += 1
                self._state = _UNARMED
                self._calm_since = None
                return None
            self._state = _EXCURSION
            self._side = side
            self._start = (t_us, p, w, yaw)
            self._lift_since = None
            self._lifted = False
        return None

    def _classify(self, t_us: int, p: int, w: int, yaw: int) -> str | None:
        sig = self.sig
        t0, p0, w0, y0 = self._start
        duration = t_us - t0
        if duration < sig.excursion_min_us or duration > sig.excursion_max_us:
            self.counters.excursion_duration += 1
            return None
        if not self._lifted:
            self.counters.no_foot_lift += 1
            return None
        swing_right = self._side > 0  # leaning left puts the weight on the left foot
        ds = (p - p0) if swing_right else (p0 - p)
        dw = w - w0
        dy = yaw - y0
        if abs(ds) >= sig.stride_on and abs(dw) < sig.width_quiet and abs(dy) < sig.yaw_quiet:
            return "forward" if ds > 0 else "back"
        if abs(dw) >= sig.width_on and abs(ds) < sig.stride_quiet and abs(dy) < sig.yaw_quiet:
            return "side_left" if (dw > 0) != swing_right else "side_right"
        if abs(dy) >= sig.yaw_on and abs(ds) < sig.stride_quiet and abs(dw) < sig.width_quiet:
            # Opening the feet apart and closing them back both turn the body toward the side the yaw lives on.
            total = y0 + yaw
            if abs(total) < sig.yaw_on // 2:
                self.counters.ambiguous_turn += 1
                return None
            return "turn_left" if total > 0 else "turn_right"
        self.counters.no_signature += 1
        return None

    def _crawl(self, t_us: int, p: int) -> str | None:
        sig = self.sig
        if p >= sig.crawl_split_on:
            side = 1
        elif p <= -sig.crawl_split_on:
            side = -1
        else:
            return None
        previous = self._crawl_side
        if side == previous:
            return None
        self._crawl_side = side
        last = self._crawl_t
        self._crawl_t = t_us
        if previous == 0:
            return None
        if t_us - last < sig.crawl_min_us:
            self.counters.crawl_too_fast += 1
            return None
        return "crawl"


class GetupDetector:
    """Recognises a stand-up motion from the floor: arms push, knees tuck into a squat, then the legs straighten.

    Lying face down the arms push with the shoulders flexed; lying on the back, with them extended. The wrong
    motion for the side the robot lies on does not stand it up.
    """

    __slots__ = ("sig", "face_down", "_stage", "_since", "_prev")

    def __init__(self, face_down: bool, sig: GaitSignature = SIGNATURE) -> None:
        self.sig = sig
        self.face_down = face_down
        self._stage = 0
        self._since: int | None = None
        self._prev: tuple[int, int, int, int] | None = None

    def feed(self, t_us: int, j: Sequence[int]) -> bool:
        """One tick of present positions -> True at the tick the robot is standing again."""
        sig = self.sig
        sr = j[1] - CENTRE
        sl = CENTRE - j[2]
        kr = j[13] - CENTRE
        kl = CENTRE - j[14]
        prev = self._prev
        self._prev = (sr, sl, kr, kl)
        if prev is not None:
            v = sig.max_rate
            if abs(sr - prev[0]) > v or abs(sl - prev[1]) > v or abs(kr - prev[2]) > v or abs(kl - prev[3]) > v:
                self._stage = 0
                self._since = None
                return False
        stage = self._stage
        if stage == 0:
            if self.face_down:
                pushing = sr >= sig.push_on and sl >= sig.push_on
            else:
                pushing = sr <= -sig.push_on and sl <= -sig.push_on
            if not pushing:
                self._since = None
            elif self._since is None:
                self._since = t_us
            elif t_us - self._since >= sig.push_hold_us:
                self._stage = 1
            return False
        if stage == 1:
            if kr >= sig.squat_knee and kl >= sig.squat_knee:
                self._stage = 2
                self._since = None
            return False
        hr = j[11] - CENTRE
        hl = CENTRE - j[12]
        lim = sig.stand_knee
        if abs(kr) <= lim and abs(kl) <= lim and abs(hr) <= lim and abs(hl) <= lim:
            if self._since is None:
                self._since = t_us
            elif t_us - self._since >= sig.stand_hold_us:
                self._stage = 0
                self._since = None
                return True
        else:
            self._since = None
        return False


def loops_back(pages: Mapping[int, Mapping], number: int) -> bool:
    """A middle page is one whose `next` chain comes back to itself (a start page only leads into the loop)."""
    seen = 0
    n = pages[number]["next"]
    while n and seen <= len(pages):
        if n == number:
            return True
        n = pages[n]["next"] if n in pages else 0
        seen += 1
    return False


def reference_trajectory(
    motion: Mapping, page: int, count: int = 1, start: Sequence[int] | None = None, max_units_per_tick: int = 9
) -> Iterator[list[int]]:
    """Joint positions, one list per 8 ms tick, for playing `page` of a project-format motion dict.

    A stand-in for controller + servos where only the shape of the trajectory matters (tests, offline checks):
    linear interpolation between key frames, pauses held, `count` middle pages before the exit page (middle pages
    are those whose `next` is another page with the same `exit`), speed rate 1, and a per-tick rate limit like an
    AX-12A's no-load speed. The real PlaybackEngine (trapezoid ramps, speed rate) lives in firmware_emu/motion.
    """
    pages = {pg["number"]: pg for pg in motion["pages"]}
    current = list(start) if start is not None else [CENTRE] * 19
    target = list(current)
    middles = 0
    number = page
    while number:
        pg = pages[number]
        is_middle = loops_back(pages, number)
        for _ in range(pg.get("repeat", 1)):
            for step in pg["steps"]:
                goal = list(target)
                for sid, pos in step["positions"].items():
                    goal[int(sid)] = int(pos)
                ticks = max(1, int(step["time"]))
                for k in range(1, ticks + 1):
                    wanted = [round(a + (b - a) * k / ticks) for a, b in zip(target, goal, strict=True)]
                    current = [c + max(-max_units_per_tick, min(max_units_per_tick, g - c))
                               for c, g in zip(current, wanted, strict=True)]
                    yield list(current)
                target = goal
                for _ in range(int(step.get("pause", 0))):
                    current = [c + max(-max_units_per_tick, min(max_units_per_tick, g - c))
                               for c, g in zip(current, target, strict=True)]
                    yield list(current)
        if is_middle:
            middles += 1
            if count and middles >= count:
                number = pg["exit"]
                continue
        number = pg["next"]
    for _ in range(25):  # let the servos settle on the last key frame
        current = [c + max(-max_units_per_tick, min(max_units_per_tick, g - c))
                   for c, g in zip(current, target, strict=True)]
        yield list(current)
