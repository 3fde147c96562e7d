"""From a pose estimate and a planned path to the next motion command for the controller: (kind, count).

A humanoid cannot steer while it walks: it turns on the spot in steps of about 15 degrees, then walks a few steps
straight, and it can side-step and walk backwards. So the loop here is: face the next waypoint (turn in whole
steps until within tolerance), then walk a few steps toward it; crawl through gate cells; side-step or back up when
the waypoint is close and to the side or behind (cheaper than turning 90 or 180 degrees and back).

Priorities, highest first: get up after a fall (the accelerometer says so), back off after a bump, finish a
look-around, start a periodic look-around (the camera sees ~52 degrees to ~1.5-2 m, so mapping needs the robot to
turn and look), follow the path. Frames taken while walking are blurred, so each look-around chunk is its own
short command: the phone gets a still frame after each.

Integer only: millimetres and binary angle units (65536 per turn); atan2 uses a start-up table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from phone_app.fixedpoint import BAU_PER_TURN, HALF_TURN, QUARTER_TURN, atan2_bau
from phone_app.fixedpoint import wrap_bau_signed as wrap_bau
from phone_app.planner import Path

KINDS = ("forward", "back", "turn_left", "turn_right", "side_left", "side_right", "crawl", "stand",
         "getup_front", "getup_back")
MAX_COUNT = 255  # PLAY carries the count in one byte

# Which way (relative to the heading) each translating motion moves the body: where a bump's obstacle is.
MOTION_BEARING_BAU = {"forward": 0, "crawl": 0, "back": HALF_TURN, "side_left": QUARTER_TURN,
                      "side_right": BAU_PER_TURN - QUARTER_TURN}
# Backing off moves away from whatever was hit.
_BACK_OFF = {"back": "forward", "side_left": "side_right", "side_right": "side_left"}


@dataclass(frozen=True)
class Command:
    kind: str
    count: int
    reason: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown motion kind {self.kind!r}; expected one of {', '.join(KINDS)}")
        if not 0 <= self.count <= MAX_COUNT:
            raise ValueError(f"count {self.count} outside 0..{MAX_COUNT}")


@dataclass(frozen=True)
class BehaviourConfig:
    turn_step_bau: int = 2731  # 15 degrees per turn step (nominal)
    heading_tolerance_bau: int = 1820  # 10 degrees: more than half a turn step, so no dithering
    crawl_tolerance_bau: int = 1365  # 7.5 degrees: line up before crawling under a gate
    max_turn_steps: int = 6
    step_mm: int = 50  # one forward step (nominal)
    max_forward_steps: int = 4
    side_step_mm: int = 30  # world/body.py NoiseProfile: side step 3 cm, crawl step 2 cm
    crawl_step_mm: int = 20
    backoff_steps: int = 2
    look_every_us: int = 60_000_000
    look_chunk_steps: int = 3  # 45 degrees per chunk, under the 52 degree field of view
    look_chunks: int = 8  # a full turn
    look_at_start: bool = False  # measured in the ideal loop: no faster to cover; 60 s period was the best of 30/60/off


class Behaviour:
    """Stateful only for the look-around and the back-off; everything else is recomputed from the inputs."""

    def __init__(self, rows: int, cols: int, cell_mm: int = 250, config: BehaviourConfig | None = None) -> None:
        self.rows, self.cols, self.cell_mm = rows, cols, cell_mm
        self.config = config or BehaviourConfig()
        self._look_left = 0  # look-around chunks still to do
        self._last_look_us: int | None = None
        self.last_kind: str | None = None  # the command we issued last (a bump happened during it)

    def cell_center(self, r: int, c: int) -> tuple[int, int]:
        half = self.cell_mm // 2
        return c * self.cell_mm + half, (self.rows - 1 - r) * self.cell_mm + half

    def cell_of(self, x_mm: int, y_mm: int) -> tuple[int, int]:
        c = min(max(int(x_mm) // self.cell_mm, 0), self.cols - 1)
        r = min(max(self.rows - 1 - int(y_mm) // self.cell_mm, 0), self.rows - 1)
        return r, c

    def start_look_around(self, now_us: int) -> None:
        self._look_left = self.config.look_chunks
        self._last_look_us = now_us

    def next_command(
        self,
        now_us: int,
        pose: Sequence[int],
        path: Path | None,
        *,
        fallen: bool = False,
        fall_side: str = "front",
        bumped: bool = False,
        target_pose: Sequence[int] | None = None,
    ) -> Command:
        """The next command. `fallen`/`fall_side` ("front" = lying face down, "back") come from the
        accelerometer (see `fall_side_from_accel`); `bumped` from a bump or load alarm since the last command."""
        cmd = self._next(now_us, pose, path, fallen, fall_side, bumped, target_pose)
        self.last_kind = cmd.kind
        return cmd

    def _next(self, now_us: int, pose: Sequence[int], path: Path | None, fallen: bool, fall_side: str,
              bumped: bool, target_pose: Sequence[int] | None) -> Command:
        cfg = self.config
        if fallen:
            self._look_left = 0
            kind = "getup_back" if fall_side == "back" else "getup_front"
            return Command(kind, 1, "fallen")
        if bumped:
            self._look_left = 0
            return Command(_BACK_OFF.get(self.last_kind or "", "back"), cfg.backoff_steps, "bump")
        if self._last_look_us is None:  # the first look-around: at once, or one period after start
            self._last_look_us = now_us - (cfg.look_every_us if cfg.look_at_start else 0)
        if self._look_left == 0 and now_us - self._last_look_us >= cfg.look_every_us:
            self.start_look_around(now_us)
        if self._look_left > 0:
            self._look_left -= 1
            return Command("turn_left", cfg.look_chunk_steps, "look_around")

        x, y, theta = int(pose[0]), int(pose[1]), int(pose[2])
        if path is None or len(path) == 0:
            self.start_look_around(now_us)
            self._look_left -= 1
            return Command("turn_left", cfg.look_chunk_steps, "no_target")
        i = self._waypoint_index(path, x, y)
        if i >= len(path):
            if target_pose is not None:
                turn = self._turn_toward(wrap_bau(int(target_pose[2]) - theta), cfg.heading_tolerance_bau)
                if turn is not None:
                    return Command(turn[0], turn[1], "face_target")
                return Command("stand", 1, "at_target")  # a still frame of what the target looks at
            self.start_look_around(now_us)
            self._look_left -= 1
            return Command("turn_left", cfg.look_chunk_steps, "at_target")
        wr, wc = path.cells[i]
        wx, wy = self.cell_center(wr, wc)
        dx, dy = wx - x, wy - y
        dist = math.isqrt(dx * dx + dy * dy)
        error = wrap_bau(atan2_bau(dy, dx) - theta)
        here = self.cell_of(x, y)
        prev_gate = i > 0 and path.crawl[i - 1] and path.cells[i - 1] == here
        if path.crawl[i] or prev_gate:
            turn = self._turn_toward(error, cfg.crawl_tolerance_bau)
            if turn is not None:
                return Command(turn[0], turn[1], "align_for_crawl")
            steps = self._count(dist + self.cell_mm // 2, cfg.crawl_step_mm, MAX_COUNT)
            return Command("crawl", steps, "gate")
        if dist <= self.cell_mm and not self._path_continues(path, i):
            side = abs(abs(error) - QUARTER_TURN) <= cfg.heading_tolerance_bau
            if side:
                kind = "side_left" if error > 0 else "side_right"
                return Command(kind, self._count(dist, cfg.side_step_mm, MAX_COUNT), "sidestep")
            if HALF_TURN - abs(error) <= cfg.heading_tolerance_bau:
                return Command("back", self._count(dist, cfg.step_mm, cfg.max_forward_steps), "step_back")
        turn = self._turn_toward(error, cfg.heading_tolerance_bau)
        if turn is not None:
            return Command(turn[0], turn[1], "face_waypoint")
        return Command("forward", self._count(dist, cfg.step_mm, cfg.max_forward_steps), "walk")

    @staticmethod
    def _path_continues(path: Path, i: int) -> bool:
        """True if the path goes on in the direction of the step into waypoint i: then turning to face it pays
        off, while a side step or a step back only suits a one-cell jog."""
        if i == 0 or i + 1 >= len(path):
            return False
        (r0, c0), (r1, c1), (r2, c2) = path.cells[i - 1], path.cells[i], path.cells[i + 1]
        return (r1 - r0, c1 - c0) == (r2 - r1, c2 - c1)

    def _waypoint_index(self, path: Path, x: int, y: int) -> int:
        """The first path cell after the one the robot is in (or nearest to, when it drifted off the path);
        len(path) when the robot is at the goal."""
        here = self.cell_of(x, y)
        cells = path.cells
        if here in cells:
            return cells.index(here) + 1
        best, best_d2 = 0, None
        for k, (r, c) in enumerate(cells):
            cx, cy = self.cell_center(r, c)
            d2 = (cx - x) ** 2 + (cy - y) ** 2
            if best_d2 is None or d2 < best_d2:
                best, best_d2 = k, d2
        return best  # head for the nearest path cell itself to rejoin the path

    def _turn_toward(self, error: int, tolerance: int) -> tuple[str, int] | None:
        if abs(error) <= tolerance:
            return None
        cfg = self.config
        steps = (abs(error) + cfg.turn_step_bau // 2) // cfg.turn_step_bau
        steps = min(max(steps, 1), cfg.max_turn_steps)
        return ("turn_left" if error > 0 else "turn_right"), steps

    @staticmethod
    def _count(dist_mm: int, step_mm: int, cap: int) -> int:
        return min(max((dist_mm + step_mm // 2) // step_mm, 1), cap)


def fall_side_from_accel(ax: int, ay: int, az: int) -> tuple[bool, str]:
    """(fallen, side) from an accelerometer reading in any integer unit, body frame x forward, z up, reading
    +1 g on z when upright. Fallen when gravity is mostly not along z; lying face down puts gravity's reaction on
    -x ("front"), lying on the back on +x ("back")."""
    # abs() written out (this runs for every 100 Hz sample): an upside-down reading is a fall whatever the rest
    fallen = az < 0 or az * 2 < (ax if ax >= 0 else -ax) + (ay if ay >= 0 else -ay)
    return fallen, ("front" if ax < 0 else "back")
