"""Writes motions/humanoid.json, the project's own motion set, from a few named postures.

The pages are authored in anatomical degrees on the joint conventions of `world.gait` (the same module the body's
step detector reads), so every walking page carries exactly the signature the detector looks for: one one-foot
phase per middle page, with one thing moving during it. Timing is in 8 ms ticks at speed rate 1.0 and no pauses
inside walking pages, so a page's duration is simply the sum of its key-frame times.

Run: `python -m motions.generate` (from the repository root) rewrites the JSON; a test checks it is up to date.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path

from world.gait import NOMINAL, SIGN, units

N = NOMINAL
LIFT_HIP_DEG = 10.0  # the swing thigh rises with the knee so the foot clears the floor
WALK_COMPLIANCE = 5
WALK_ACCEL = 3
SLOW_ACCEL = 8


@dataclass(frozen=True)
class Stance:
    """A double-support posture of the walking family (anatomical degrees)."""

    hip_r: float = N.crouch_hip_deg
    hip_l: float = N.crouch_hip_deg
    roll_r: float = 0.0
    roll_l: float = 0.0
    yaw: float = 0.0
    arm_r: float = 0.0
    arm_l: float = 0.0


def positions(deg: dict[int, float]) -> dict[str, int]:
    """Anatomical degrees (missing joints at 0) -> servo positions for all 18 joints."""
    out = {}
    for sid in range(1, 19):
        pos = 512 + SIGN[sid] * units(deg.get(sid, 0.0))
        if not 0 <= pos <= 1023:
            raise ValueError(f"joint {sid}: {deg.get(sid)} deg is outside the servo's range")
        out[str(sid)] = pos
    return out


def arms(shoulder_r: float = 0.0, shoulder_l: float = 0.0, roll: float = 10.0, elbow: float = 30.0) -> dict:
    return {1: shoulder_r, 2: shoulder_l, 3: roll, 4: roll, 5: elbow, 6: elbow}


def legs(hip_r: float, hip_l: float, knee_r: float, knee_l: float, *, pitch: float = 0.0, lean: float = 0.0,
         roll_r: float = 0.0, roll_l: float = 0.0, yaw: float = 0.0, ankle_r: float | None = None,
         ankle_l: float | None = None) -> dict:
    """Leg joints; ankle pitch keeps the feet flat (knee - hip) plus a torso pitch sway unless given."""
    return {
        8: yaw, 9: roll_r, 10: roll_l, 11: hip_r, 12: hip_l, 13: knee_r, 14: knee_l,
        15: (knee_r - hip_r + pitch) if ankle_r is None else ankle_r,
        16: (knee_l - hip_l + pitch) if ankle_l is None else ankle_l,
        17: lean, 18: lean,
    }  # fmt: skip


def stance_pose(s: Stance, *, lean: float = 0.0, pitch: float = 0.0, lift: str = "", half_to: Stance | None = None
                ) -> dict:
    if half_to is not None:
        s = Stance(*(((a + b) / 2) for a, b in zip(_values(s), _values(half_to), strict=True)))
    knee = N.crouch_knee_deg
    hip_r, hip_l, knee_r, knee_l = s.hip_r, s.hip_l, knee, knee
    if lift == "R":
        hip_r, knee_r = hip_r + LIFT_HIP_DEG, knee + N.lift_deg
    elif lift == "L":
        hip_l, knee_l = hip_l + LIFT_HIP_DEG, knee + N.lift_deg
    deg = arms(s.arm_r, s.arm_l)
    deg.update(legs(hip_r, hip_l, knee_r, knee_l, pitch=pitch, lean=lean, roll_r=s.roll_r, roll_l=s.roll_l,
                    yaw=s.yaw))
    # The swing foot stays parallel to the floor: its ankle follows its own knee and hip, without the torso sway.
    if lift == "R":
        deg[15] = knee_r - hip_r
    elif lift == "L":
        deg[16] = knee_l - hip_l
    return deg


def _values(s: Stance) -> tuple[float, ...]:
    return (s.hip_r, s.hip_l, s.roll_r, s.roll_l, s.yaw, s.arm_r, s.arm_l)


def step(deg: dict, time: int, pause: int = 0) -> dict:
    return {"positions": positions(deg), "pause": pause, "time": time}


def one_foot_phase(swing: str, before: Stance, after: Stance, pitch: float) -> list[dict]:
    """Seven key frames, 50 ticks (0.40 s): lean onto the support foot, lift, move half, move all, lower, centre."""
    lean = -N.lean_deg if swing == "L" else N.lean_deg  # swinging left means standing on the right foot
    return [
        step(stance_pose(before, lean=lean, pitch=pitch), 7),
        step(stance_pose(before, lean=lean, pitch=pitch, lift=swing), 7),
        step(stance_pose(before, lean=lean, pitch=pitch, lift=swing, half_to=after), 7),
        step(stance_pose(after, lean=lean, pitch=pitch, lift=swing), 7),
        step(stance_pose(after, lean=lean, pitch=pitch), 7),
        step(stance_pose(after), 8),
        step(stance_pose(after), 7),
    ]


def page(number: int, name: str, steps: list[dict], *, next_page: int = 0, exit_page: int = 0,
         accel: int = WALK_ACCEL) -> dict:
    if not 1 <= len(steps) <= 7:
        raise ValueError(f"page {number} {name}: {len(steps)} steps (1..7 allowed)")
    return {
        "number": number, "name": name, "next": next_page, "exit": exit_page, "repeat": 1, "speed_rate": 1.0,
        "accel": accel, "compliance": {str(sid): WALK_COMPLIANCE for sid in range(1, 19)}, "steps": steps,
    }  # fmt: skip


STAND = {**arms(0.0, 0.0, 8.0, 20.0), **legs(0.0, 0.0, 0.0, 0.0)}
CROUCH = stance_pose(Stance())


def walking_family(base: int, prefix: str, first: str, a: Stance, b: Stance, start: Stance, pitch: float
                   ) -> list[dict]:
    """Start, two looping middle pages and an end page.

    The first middle page swings `first` and goes from stance `a` to `b`, the second swings the other foot from `b`
    back to `a`. The start page shuffles from standing into `a` and the end page back to standing, both in double
    support, so they do not count as steps (MOTION_DONE counts middle pages; so does the body).
    """
    other = "R" if first == "L" else "L"
    start_no, mid1, mid2, end_no = base, base + 1, base + 2, base + 3
    return [
        page(start_no, f"{prefix}_S", [step(CROUCH, 25), step(stance_pose(start), 15)], next_page=mid1,
             exit_page=end_no),
        page(mid1, f"{prefix}_M_{first}", one_foot_phase(first, a, b, pitch), next_page=mid2, exit_page=end_no),
        page(mid2, f"{prefix}_M_{other}", one_foot_phase(other, b, a, pitch), next_page=mid1, exit_page=end_no),
        page(end_no, f"{prefix}_E", [step(CROUCH, 20), step(STAND, 20)]),
    ]


def crawl_family(base: int) -> list[dict]:
    """Down on the knees and forearms, then one knee forward per middle page (1.6 s), then back up."""

    def crawl(hip_r: float, hip_l: float, arm_r: float, arm_l: float) -> dict:
        deg = arms(arm_r, arm_l, 10.0, 10.0)
        deg.update(legs(hip_r, hip_l, N.crawl_knee_deg, N.crawl_knee_deg, ankle_r=-30.0, ankle_l=-30.0))
        return deg

    h, s = N.crawl_hip_deg, N.crawl_split_deg
    squat = {**arms(30.0, 30.0), **legs(h, h, N.crawl_knee_deg, N.crawl_knee_deg)}
    right_fwd = (h + s, h - s, 65.0, 85.0)   # right knee forward, left arm forward
    left_fwd = (h - s, h + s, 85.0, 65.0)

    def knee_swap(frm: tuple, to: tuple) -> list[dict]:
        def mix(f: float) -> dict:
            return crawl(*(a + (b - a) * f for a, b in zip(frm, to, strict=True)))

        return [step(mix(0.0), 28), step(mix(0.25), 29), step(mix(0.5), 29), step(mix(0.75), 28),
                step(mix(1.0), 29), step(mix(1.0), 29), step(mix(1.0), 28)]

    start_no, mid_l, mid_r, end_no = base, base + 1, base + 2, base + 3
    rise = {**arms(), **legs(30.0, 30.0, 50.0, 50.0)}
    return [
        page(start_no, "CRAWL_S", [step(squat, 40), step(crawl(h, h, 75.0, 75.0), 50), step(crawl(*right_fwd), 40)],
             next_page=mid_l, exit_page=end_no, accel=SLOW_ACCEL),
        page(mid_l, "CRAWL_M_L", knee_swap(right_fwd, left_fwd), next_page=mid_r, exit_page=end_no,
             accel=SLOW_ACCEL),
        page(mid_r, "CRAWL_M_R", knee_swap(left_fwd, right_fwd), next_page=mid_l, exit_page=end_no,
             accel=SLOW_ACCEL),
        page(end_no, "CRAWL_E", [step(crawl(h, h, 30.0, 30.0), 50), step(squat, 50), step(rise, 50),
                                 step(STAND, 40)], accel=SLOW_ACCEL),
    ]


def getup_page(number: int, name: str, face_down: bool) -> dict:
    """Arms push (shoulders flexed lying face down, extended lying on the back), tuck, squat, stand: 2.6 s."""
    push = 90.0 if face_down else -90.0
    settle = 30.0 if face_down else -30.0
    fold_hip = 60.0 if face_down else 80.0  # face down the hips jackknife; on the back the torso sits up
    frames = [
        ({**arms(push, push, 10.0, 0.0), **legs(0.0, 0.0, 0.0, 0.0)}, 40),
        ({**arms(push, push, 10.0, 0.0), **legs(fold_hip, fold_hip, 0.0, 0.0, ankle_r=0.0, ankle_l=0.0)}, 40),
        ({**arms(push, push, 10.0, 0.0), **legs(100.0, 100.0, 120.0, 120.0, ankle_r=-10.0, ankle_l=-10.0)}, 45),
        ({**arms(settle, settle, 10.0, 10.0), **legs(90.0, 90.0, 120.0, 120.0, ankle_r=30.0, ankle_l=30.0)}, 45),
        ({**arms(0.0, 0.0), **legs(70.0, 70.0, 110.0, 110.0)}, 45),
        ({**arms(0.0, 0.0), **legs(35.0, 35.0, 60.0, 60.0)}, 45),
    ]
    steps = [step(deg, t) for deg, t in frames] + [step(STAND, 50, pause=20)]
    return page(number, name, steps, accel=SLOW_ACCEL)


def build_motion_set() -> dict:
    """The whole motion set as the project-format dict."""
    s = N.split_deg
    hip = N.crouch_hip_deg
    swing_arm = 15.0
    right_front = Stance(hip_r=hip + s, hip_l=hip - s, arm_r=-swing_arm, arm_l=swing_arm)
    left_front = Stance(hip_r=hip - s, hip_l=hip + s, arm_r=swing_arm, arm_l=-swing_arm)
    together = Stance()
    yaw_left = replace(together, yaw=N.yaw_deg)
    yaw_right = replace(together, yaw=-N.yaw_deg)
    left_open = replace(together, roll_l=N.width_deg)
    right_open = replace(together, roll_r=N.width_deg)
    pitch = N.pitch_sway_deg

    pages = [
        page(1, "Stand", [step(STAND, 40)]),
        page(2, "Walk Ready", [step(CROUCH, 40)]),
        # forward: the right foot starts in front, so the left swings first from behind to the front
        *walking_family(10, "F", "L", right_front, left_front, right_front, pitch),
        # back: the right foot starts behind, the left swings from the front to behind
        *walking_family(20, "B", "L", left_front, right_front, left_front, -pitch),
        # turns: the foot on the turning side opens the yaw, the other closes it
        *walking_family(30, "LT", "L", together, yaw_left, together, 0.0),
        *walking_family(40, "RT", "R", together, yaw_right, together, 0.0),
        # side steps: the leading foot opens the stance, the other closes it
        *walking_family(50, "L", "L", together, left_open, together, 0.0),
        *walking_family(60, "R", "R", together, right_open, together, 0.0),
        *crawl_family(70),
        getup_page(80, "F getup", face_down=True),
        getup_page(81, "B getup", face_down=False),
    ]
    commands = {
        "forward": 10, "back": 20, "turn_left": 30, "turn_right": 40, "side_left": 50, "side_right": 60,
        "crawl": 70, "stand": 1, "getup_front": 80, "getup_back": 81,
    }  # fmt: skip
    return {
        "format": "maslam-motion",
        "version": 1,
        "name": "maslam humanoid (project-authored)",
        "joints": list(range(1, 19)),
        "commands": commands,
        "pages": pages,
    }


def render() -> str:
    """The JSON text exactly as committed: one key frame per line, so a page edit is a readable diff."""
    motion = build_motion_set()
    head = {k: v for k, v in motion.items() if k != "pages"}
    lines = ["{"]
    for key, value in head.items():
        lines.append(f" {json.dumps(key)}: {json.dumps(value)},")
    lines.append(' "pages": [')
    for i, pg in enumerate(motion["pages"]):
        fields = {k: v for k, v in pg.items() if k != "steps"}
        lines.append("  " + json.dumps(fields)[:-1] + ', "steps": [')
        steps = [f"   {json.dumps(st)}" for st in pg["steps"]]
        lines.append(",\n".join(steps))
        lines.append("  ]}" + ("," if i < len(motion["pages"]) - 1 else ""))
    lines.append(" ]")
    lines.append("}")
    text = "\n".join(lines) + "\n"
    if json.loads(text) != motion:  # the layout must never change the data
        raise AssertionError("rendered motion JSON does not round-trip")
    return text


def main(argv: list[str] | None = None) -> int:
    out = Path(argv[0]) if argv else Path(__file__).with_name("humanoid.json")
    out.write_text(render(), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
