"""Exploration for the LiDAR robot: wall tracking (the dissertation's Figure 9), random walk, and the paper's
frontier rule, so the three can be compared on the same robot.

Wall tracking, as section 6.4 describes its flowchart: drive straight ahead; when an obstacle is closer than
`obstacle_m` in front, turn on the spot (always the same way, `turn_sign`) until the front is clear again,
then drive on. It is cheap and needs no map, and it tends to circle the same walls.

Random walk, the dissertation's first baseline: drive straight for a random time (exponential, mean
`run_mean_s`) or until an obstacle is in front, then turn on the spot through a random angle.

Frontier (the humanoid paper's rule, phone_app.explore): go to the nearest reachable frontier cell of the
robot's own occupancy map (a seen free cell with an unseen 4-neighbour, phone_app.explore.frontier_mask) whose
distance to every other robot exceeds the sensor's range; if no frontier satisfies that, the rule is relaxed.
Paths are 8-connected Dijkstra over cells the map knows are free (no corner cutting past an occupied cell).
This robot's state is float metres and radians; it is not integer-only like the phone. With no frontier left it
falls back to wall tracking and looks for a frontier again every REPLAN_S.

All three look at the scan's front sector for safety: nothing drives into a wall it can see.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lidar_app import plan_kernel
from phone_app.explore import frontier_mask

log = logging.getLogger(__name__)

OBSTACLE_M = 0.30          # m: an obstacle this close in front starts a turn (wall tracking, random walk)
CLEAR_M = 0.45             # m: the turn ends when the front is clear this far
FRONT_HALF_ANGLE = math.radians(30.0)  # rad: half-width of the front sector
STOP_M = 0.14              # m: closer than this in front, any strategy turns on the spot
TURN_SIGN = 1              # +1 turn left (counter-clockwise), -1 right
RUN_MEAN_S = 6.0           # s: random walk, mean straight run
HEADING_GAIN = 2.0         # 1/s: frontier path following, ω = gain · heading error
TURN_IN_PLACE = math.radians(35.0)  # rad: heading errors above this turn on the spot
LOOKAHEAD_CELLS = 1        # path cells ahead aimed at (more cuts past wall corners)
PROGRESS_TIMEOUT_S = 25.0  # s: a frontier target not reached in this long is blacklisted
REPLAN_S = 0.5             # s: the frontier choice and path are refreshed this often (or when off the path)


class Strategy(enum.StrEnum):
    WALL = "wall"
    RANDOM = "random"
    FRONTIER = "frontier"


def front_distance(angles: np.ndarray, ranges: np.ndarray, half_angle: float = FRONT_HALF_ANGLE,
                   heading: float = 0.0) -> float:
    """Nearest return within `half_angle` of `heading` (robot frame); inf when nothing is in range there."""
    rel = (np.asarray(angles) - heading + math.pi) % (2.0 * math.pi) - math.pi
    sector = np.abs(rel) <= half_angle
    r = np.asarray(ranges)[sector]
    return float(r.min()) if r.size else math.inf


def open_side(angles: np.ndarray, ranges: np.ndarray) -> int:
    """+1 when there is more room on the left than on the right."""
    rel = (np.asarray(angles) + math.pi) % (2.0 * math.pi) - math.pi
    r = np.where(np.isfinite(ranges), ranges, 10.0)
    left = r[(rel > 0.3) & (rel < 1.9)]
    right = r[(rel < -0.3) & (rel > -1.9)]
    return 1 if (left.mean() if left.size else 0.0) >= (right.mean() if right.size else 0.0) else -1


class WallTracker:
    """Figure 9: forward until an obstacle, turn until not facing it, continue."""

    def __init__(self, v_max: float, omega_max: float, turn_sign: int = TURN_SIGN) -> None:
        self.v_max, self.omega_max, self.turn_sign = v_max, omega_max, turn_sign
        self.turning = False

    def command(self, angles: np.ndarray, ranges: np.ndarray) -> tuple[float, float]:
        front = front_distance(angles, ranges)
        if self.turning and front > CLEAR_M:
            self.turning = False
        elif not self.turning and front < OBSTACLE_M:
            self.turning = True
        if self.turning:
            return 0.0, self.turn_sign * self.omega_max
        return self.v_max, 0.0


class RandomWalk:
    """Straight runs of random length, random turns on the spot; `rng` is the caller's stream."""

    def __init__(self, v_max: float, omega_max: float, rng: np.random.Generator) -> None:
        self.v_max, self.omega_max, self.rng = v_max, omega_max, rng
        self.run_left_s = float(rng.exponential(RUN_MEAN_S))
        self.turn_left_s = 0.0
        self.turn_sign = 1

    def command(self, angles: np.ndarray, ranges: np.ndarray, dt: float) -> tuple[float, float]:
        if self.turn_left_s > 0:
            self.turn_left_s -= dt
            if self.turn_left_s <= 0 and front_distance(angles, ranges) < OBSTACLE_M:
                self.turn_left_s = 0.3  # still facing it: keep turning a little
            return 0.0, self.turn_sign * self.omega_max
        self.run_left_s -= dt
        if self.run_left_s <= 0 or front_distance(angles, ranges) < OBSTACLE_M:
            angle = float(self.rng.uniform(math.pi / 4, math.pi))
            self.turn_sign = 1 if self.rng.random() < 0.5 else -1
            self.turn_left_s = angle / self.omega_max
            self.run_left_s = float(self.rng.exponential(RUN_MEAN_S))
            return 0.0, self.turn_sign * self.omega_max
        return self.v_max, 0.0


@dataclass
class FrontierCounters:
    targets: int = 0
    reached: int = 0
    timeouts: int = 0
    relaxed: int = 0
    no_frontier: int = 0


def plan(passable: np.ndarray, start: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """8-connected Dijkstra from `start` over passable cells; a diagonal step needs both side cells passable.
    Returns (cost in cells, parent index as row * cols + col, -1 at the start and unreached). Compiled
    (`lidar_app.plan_kernel`)."""
    return plan_kernel.dijkstra(np.ascontiguousarray(passable, dtype=np.bool_), int(start[0]), int(start[1]))


class FrontierExplorer:
    """The paper's frontier rule on the LiDAR robot's float map."""

    def __init__(self, rows: int, cols: int, cell_m: float, v_max: float, omega_max: float,
                 sensor_range_m: float) -> None:
        self.rows, self.cols, self.cell_m = rows, cols, cell_m
        self.v_max, self.omega_max, self.sensor_range_m = v_max, omega_max, sensor_range_m
        self.visited = np.zeros((rows, cols), dtype=bool)
        self.blacklist: set[tuple[int, int]] = set()
        self.target: tuple[int, int] | None = None
        self.path: list[tuple[int, int]] = []
        self._target_since_s = 0.0
        self._planned_s = -math.inf
        self._none_left = False  # the last choice found no frontier at all
        self.counters = FrontierCounters()
        self.fallback = WallTracker(v_max, omega_max)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        c = min(max(int(math.floor(x / self.cell_m)), 0), self.cols - 1)
        r = min(max(self.rows - 1 - int(math.floor(y / self.cell_m)), 0), self.rows - 1)
        return r, c

    def centre(self, cell: tuple[int, int]) -> tuple[float, float]:
        return ((cell[1] + 0.5) * self.cell_m, (self.rows - cell[0] - 0.5) * self.cell_m)

    def _choose(self, now_s: float, occupied: np.ndarray, seen: np.ndarray, free: np.ndarray,
                here: tuple[int, int], others: Sequence[tuple[float, float]]) -> np.ndarray:
        passable = (free | self.visited) & ~occupied
        passable[here] = True
        dist, parent = plan(passable, here)
        grid = occupied.astype(np.uint8)
        frontiers = frontier_mask(grid, seen | occupied, self.visited) & passable & np.isfinite(dist)
        cells = [(int(r), int(c)) for r, c in np.argwhere(frontiers)
                 if (int(r), int(c)) not in self.blacklist and (int(r), int(c)) != here]
        self._none_left = not cells
        if not cells:
            self.target = None
            self.counters.no_frontier += 1
            return parent
        allowed = [cell for cell in cells if all(math.dist(self.centre(cell), o) > self.sensor_range_m
                                                 for o in others)]
        if not allowed:
            allowed = cells
            self.counters.relaxed += 1
        best = min(allowed, key=lambda cell: (dist[cell], cell))
        if best != self.target:
            self.target = best
            self._target_since_s = now_s
            self.counters.targets += 1
        return parent

    def bumped(self) -> None:
        """The wheels stalled against something: choose again (and, with the path, maybe another target)."""
        self._planned_s = -math.inf

    def command(self, now_s: float, pose: tuple[float, float, float], occupied: np.ndarray, seen: np.ndarray,
                free: np.ndarray, angles: np.ndarray, ranges: np.ndarray,
                others: Sequence[tuple[float, float]] = ()) -> tuple[float, float]:
        """(v, ω) toward the chosen frontier from the estimated `pose`; replans every call."""
        x, y, th = pose
        here = self.cell_of(x, y)
        self.visited[here] = True
        if self.target is not None:
            if here == self.target:
                self.counters.reached += 1
                self.blacklist.clear()
                self.target = None
            elif now_s - self._target_since_s > PROGRESS_TIMEOUT_S:
                self.blacklist.add(self.target)
                self.counters.timeouts += 1
                self.target = None
        if self.target is None and self._none_left and now_s - self._planned_s < REPLAN_S:
            return self.fallback.command(angles, ranges)  # no frontier at the last look: look again in REPLAN_S
        if self.target is None or here not in self.path or now_s - self._planned_s >= REPLAN_S:
            previous = self.target
            parent = self._choose(now_s, occupied, seen, free, here, others)
            self._planned_s = now_s
            if self.target is None:
                self.path = []
                return self.fallback.command(angles, ranges)
            if previous is not None and previous != self.target:
                log.debug("frontier target %s -> %s", previous, self.target)
            path = [self.target]
            while parent[path[-1]] >= 0:
                p = int(parent[path[-1]])
                path.append((p // self.cols, p % self.cols))
            path.reverse()  # here ... target
            self.path = path
        path = self.path[self.path.index(here):]
        aim = path[min(LOOKAHEAD_CELLS, len(path) - 1)]
        ax, ay = self.centre(aim)
        error = (math.atan2(ay - y, ax - x) - th + math.pi) % (2.0 * math.pi) - math.pi
        omega = max(-self.omega_max, min(self.omega_max, HEADING_GAIN * error))
        if abs(error) > TURN_IN_PLACE:
            return 0.0, omega
        v = self.v_max * math.cos(error)
        if front_distance(angles, ranges, FRONT_HALF_ANGLE, 0.0) < STOP_M:
            return 0.0, open_side(angles, ranges) * self.omega_max
        return v, omega
