"""Frontier exploration on the robot's own map: which cell to go to next, and the path there.

A frontier cell is a seen, landmark-free cell with an unseen 4-neighbour. The paper's rule (section 5.4) is the
default: the target must be a frontier whose distance to the nearest other robot exceeds the maximum sensor
range, so two robots do not map the same area. The coordinated policy instead adds a cost near other robots'
targets and poses (the MinPos / Burgard idea), which keeps every frontier available but spreads the team.

Lessons from explore_lite: target the nearest *reachable frontier cell* (a centroid may sit inside a wall),
blacklist a target after a progress timeout, and clear the blacklist on success (it never is, there). A bump or
load alarm is evidence of an obstacle in front of the robot; it is kept for a while (another robot may have
been the obstacle) and forces a replan. With no frontier left, the robot goes to look again at the weakest
(lowest-recency) landmark, and failing that rotates in place.

All arithmetic is integer: millimetres, binary angle units (65536 per turn), path costs from planner.py.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from phone_app import planner
from phone_app.fixedpoint import BAU_PER_TURN
from phone_app.fixedpoint import atan2_bau as _bearing
from phone_app.fixedpoint import wrap_bau_signed as _wrap
from phone_app.planner import CostModel, Path, Terrain
from phone_app.ranges import MAX_SENSOR_RANGE_MM

log = logging.getLogger(__name__)

_TURN_STEP_BAU = 2731  # 15 degrees, one turn step of the gait

# Heading (bau) of the unit vector (dx east, dy north) for each of the 8 neighbour directions.
_HEADING = {(1, 0): 0, (1, 1): 8192, (0, 1): 16384, (-1, 1): 24576,
            (-1, 0): 32768, (-1, -1): 40960, (0, -1): 49152, (1, -1): 57344}


class Policy(enum.StrEnum):
    PAPER = "paper"
    COORDINATED = "coordinated"


@dataclass(frozen=True)
class OtherRobot:
    """What we know of another robot (team.Teammate has the same two fields and works too)."""

    pose: tuple[int, int, int]
    target: tuple[int, int, int] | None = None


@dataclass(frozen=True)
class Plan:
    """The explorer's decision. `target` is None when the robot should look around in place."""

    target: tuple[int, int] | None
    target_pose: tuple[int, int, int] | None  # x_mm, y_mm, theta_bau (facing the unknown)
    path: Path | None
    reason: str  # "frontier", "frontier (rule relaxed)", "revisit", "look_around"
    replanned: bool


@dataclass
class ExploreCounters:
    targets_chosen: int = 0
    targets_reached: int = 0
    progress_timeouts: int = 0
    bumps: int = 0
    rule_relaxed: int = 0
    no_frontier: int = 0
    walled_in: int = 0  # nothing reachable: planned through mapped walls (false landmarks?)


def frontier_mask(
    grid: np.ndarray, seen: np.ndarray, known_free: np.ndarray | None = None, gates: np.ndarray | None = None
) -> np.ndarray:
    """Seen (or stood-on) landmark-free cells with at least one unseen, landmark-free 4-neighbour in the map.
    Gate cells count as passable too: the unknown behind a gate has no seen free cell next to it, and the only
    way to see it is to crawl under the gate."""
    known = seen.astype(bool)
    if known_free is not None:
        known = known | known_free.astype(bool)
    free = known & (grid == 0)
    if gates is not None:
        free = free | ((grid > 0) & gates.astype(bool))
    unseen = ~(known | (grid > 0))  # a landmark cell is known (occupied) even if no ray was marked through it
    edge = np.zeros_like(free)
    edge[1:, :] |= unseen[:-1, :]
    edge[:-1, :] |= unseen[1:, :]
    edge[:, 1:] |= unseen[:, :-1]
    edge[:, :-1] |= unseen[:, 1:]
    return free & edge


def _isqrt(v: int) -> int:
    return math.isqrt(max(0, v))


class Explorer:
    """Keeps one target until it is reached, stops being a frontier, is blacklisted, or an obstacle shows up;
    replans the path on every call (cheap on a 16x16 or 64x64 grid)."""

    def __init__(
        self,
        rows: int,
        cols: int,
        cell_mm: int = 250,
        *,
        policy: Policy | str = Policy.PAPER,
        sensor_range_mm: int = MAX_SENSOR_RANGE_MM,
        progress_timeout_us: int = 30_000_000,
        obstacle_ttl_us: int = 60_000_000,
        coord_target_radius_mm: int | None = None,
        coord_target_cost: int = 200,
        coord_pose_cost: int = 100,
        coord_rank_cost: int = 100,
        cost_model: CostModel | None = None,
        turn_cost: int = 3,
    ) -> None:
        self.rows, self.cols, self.cell_mm = rows, cols, cell_mm
        self.policy = Policy(policy)
        self.sensor_range_mm = sensor_range_mm
        self.progress_timeout_us = progress_timeout_us
        self.obstacle_ttl_us = obstacle_ttl_us
        self.coord_target_radius_mm = coord_target_radius_mm or sensor_range_mm
        self.coord_target_cost = coord_target_cost
        self.coord_pose_cost = coord_pose_cost
        self.coord_rank_cost = coord_rank_cost
        self.cost_model = cost_model or CostModel()
        self.turn_cost = turn_cost
        self.counters = ExploreCounters()
        self.visited = np.zeros((rows, cols), dtype=bool)
        self.obstacle_until_us = np.zeros((rows, cols), dtype=np.int64)  # bump evidence, expiring
        self.blacklist: set[tuple[int, int]] = set()
        self.target: tuple[int, int] | None = None
        self._target_reason = ""
        self._best_remaining = 0
        self._last_progress_us = 0
        self._replan = True
        self._look_at: tuple[int, int] | None = None
        self._arrived = False
        self._relaxed = False
        self.exhausted = np.zeros((rows, cols), dtype=bool)  # frontier cells we stood on and still saw nothing

    # -- geometry --

    def cell_of(self, x_mm: int, y_mm: int) -> tuple[int, int]:
        """The cell under a point, clamped into the map (a pose estimate may stray outside)."""
        c = min(max(int(x_mm) // self.cell_mm, 0), self.cols - 1)
        r = min(max(self.rows - 1 - int(y_mm) // self.cell_mm, 0), self.rows - 1)
        return r, c

    def cell_center(self, r: int, c: int) -> tuple[int, int]:
        half = self.cell_mm // 2
        return c * self.cell_mm + half, (self.rows - 1 - r) * self.cell_mm + half

    def _dist_mm(self, cell: tuple[int, int], x: int, y: int) -> int:
        cx, cy = self.cell_center(*cell)
        return _isqrt((cx - x) ** 2 + (cy - y) ** 2)

    # -- evidence --

    def mark_visited(self, pose: Sequence[int]) -> None:
        """The robot stands here: the cell is free, whatever the map says."""
        self.visited[self.cell_of(pose[0], pose[1])] = True

    def report_bump(self, now_us: int, pose: Sequence[int], bearing_bau: int = 0) -> tuple[int, int] | None:
        """A bump or load alarm while moving toward `bearing_bau` (relative to the heading; see
        behaviour.MOTION_BEARING_BAU): mark the cell just that way as an obstacle for `obstacle_ttl_us` and force
        a replan. Returns the marked cell, or None when that way lies the arena border (not an obstacle cell)."""
        here = self.cell_of(pose[0], pose[1])
        heading = (int(pose[2]) + int(bearing_bau)) % BAU_PER_TURN
        ux, uy = unit_vector_1024(heading)
        cell: tuple[int, int] | None = None
        for reach in (self.cell_mm // 2 + self.cell_mm // 4, self.cell_mm):
            x, y = int(pose[0]) + ux * reach // 1024, int(pose[1]) + uy * reach // 1024
            if not (0 <= x < self.cols * self.cell_mm and 0 <= y < self.rows * self.cell_mm):
                break  # the border: robots cannot cross it, and it is not a map cell
            if self.cell_of(x, y) != here:
                cell = self.cell_of(x, y)
                break
        if cell is not None:
            self.obstacle_until_us[cell] = now_us + self.obstacle_ttl_us
            self.visited[cell] = False
        self.counters.bumps += 1
        self._replan = True
        log.info("bump at %s: obstacle evidence in cell %s", here, cell)
        return cell

    def obstacles(self, now_us: int) -> np.ndarray:
        return self.obstacle_until_us > now_us

    # -- decision --

    def terrain(self, now_us: int, grid: np.ndarray, seen: np.ndarray, gates: np.ndarray | None = None,
                relaxed: bool = False) -> Terrain:
        """`relaxed`: every mapped wall is soft (only bump evidence blocks) -- the way out when the map, false
        landmarks included, walls the robot in."""
        model = dataclasses.replace(self.cost_model, soft_below=256) if relaxed else self.cost_model
        return planner.build_terrain(grid, seen, cell_mm=self.cell_mm, gates=gates, obstacles=self.obstacles(now_us),
                                     known_free=self.visited, model=model)

    def update(
        self,
        now_us: int,
        grid: np.ndarray,
        seen: np.ndarray,
        pose: Sequence[int],
        others: Sequence[OtherRobot] = (),
        gates: np.ndarray | None = None,
    ) -> Plan:
        """Decide where to go from `pose` given the map and the other robots we know of."""
        if grid.shape != (self.rows, self.cols) or seen.shape != grid.shape:
            raise ValueError(f"map arrays {grid.shape}/{seen.shape}, explorer is {self.rows}x{self.cols}")
        self.mark_visited(pose)
        here = self.cell_of(pose[0], pose[1])
        t = self.terrain(now_us, grid, seen, gates, relaxed=self._relaxed and self.target is not None)
        dist, parent = planner.dijkstra(t, here)
        frontiers = frontier_mask(grid, seen, self.visited, t.gate) & ~t.blocked & ~self.exhausted

        replanned = self._replan
        reason = ""
        if self.target is not None:
            tr = self.target
            if tr == here:
                if self._target_reason.startswith("frontier") and frontiers[tr] and not self._arrived:
                    self._arrived = True  # stay one more decision: behaviour turns to face the unknown
                    reason = "arriving"
                else:
                    if frontiers[tr]:
                        self.exhausted[tr] = True  # looked from here and it is still unknown: not again
                    reason = "reached"
            elif self._target_reason.startswith("frontier") and not frontiers[tr]:
                reason = "reached"  # its unknown neighbours got mapped on the way
            if reason == "reached":
                self.counters.targets_reached += 1
                self.blacklist.clear()
                self.target = None
            elif dist[tr] >= planner.UNREACHABLE:
                self.target = None
            elif reason == "":
                remaining = int(dist[tr])
                if remaining < self._best_remaining:
                    self._best_remaining = remaining
                    self._last_progress_us = now_us
                elif now_us - self._last_progress_us > self.progress_timeout_us:
                    log.info("no progress toward %s for %d us: blacklisted", tr, now_us - self._last_progress_us)
                    self.blacklist.add(tr)
                    self.counters.progress_timeouts += 1
                    self.target = None
            if self._replan:
                self.target = None
        self._replan = False

        if self.target is None:
            replanned = True
            self._relaxed = False
            self._choose(now_us, grid, frontiers, dist, pose, others, revisit=False)
            if self.target is None and frontiers.any():
                # Frontiers exist but none is reachable: walled in, most likely by false landmarks.
                rt = self.terrain(now_us, grid, seen, gates, relaxed=True)
                rdist, rparent = planner.dijkstra(rt, here)
                rfrontiers = frontier_mask(grid, seen, self.visited, rt.gate) & ~rt.blocked & ~self.exhausted
                self._choose(now_us, grid, rfrontiers, rdist, pose, others, revisit=False)
                if self.target is not None:
                    t, dist, parent = rt, rdist, rparent
                    self._relaxed = True
                    self._target_reason += " (through weak walls)"
                    self.counters.walled_in += 1
            if self.target is None:
                self._choose(now_us, grid, frontiers, dist, pose, others)
        if self.target is None:
            return Plan(None, None, None, "look_around", replanned)
        path = planner.path_from(t, dist, parent, self.target)
        return Plan(self.target, self._target_pose(self.target, seen, grid), path, self._target_reason, replanned)

    def force_replan(self) -> None:
        self._replan = True

    def _choose(self, now_us: int, grid: np.ndarray, frontiers: np.ndarray, dist: np.ndarray,
                pose: Sequence[int], others: Sequence[OtherRobot], revisit: bool = True) -> None:
        here = self.cell_of(pose[0], pose[1])
        reachable = dist < planner.UNREACHABLE
        candidates = [(int(r), int(c)) for r, c in np.argwhere(frontiers & reachable)
                      if (int(r), int(c)) not in self.blacklist and (int(r), int(c)) != here]
        choice = None
        reason = "frontier"
        if candidates:
            if self.policy is Policy.PAPER:
                allowed = [cell for cell in candidates if self._far_from_others(cell, others)]
                if not allowed:
                    allowed = candidates
                    reason = "frontier (rule relaxed)"
                    self.counters.rule_relaxed += 1
                choice = min(allowed, key=lambda cell: (int(dist[cell]) + self._turning(cell, pose), cell))
            else:
                choice = min(candidates, key=lambda cell: (int(dist[cell]) + self._turning(cell, pose)
                                                           + self._crowding(cell, others, pose), cell))
        elif revisit:
            self.counters.no_frontier += 1
            choice = self._revisit(grid, dist, here)
            reason = "revisit"
        self.target = choice
        self._target_reason = reason
        self._arrived = False
        if choice is not None:
            self.counters.targets_chosen += 1
            self._best_remaining = int(dist[choice])
            self._last_progress_us = now_us
            log.debug("target %s (%s), cost %d", choice, reason, int(dist[choice]))

    def _turning(self, cell: tuple[int, int], pose: Sequence[int]) -> int:
        """Cost of turning to face `cell`: a humanoid turns on the spot, 15 degrees a step, so among equally near
        frontiers the one ahead is cheaper (and the robot stops dithering between two sides)."""
        x, y = self.cell_center(*cell)
        error = abs(_wrap(_bearing(y - int(pose[1]), x - int(pose[0])) - int(pose[2])))
        return self.turn_cost * (error // _TURN_STEP_BAU)

    def _far_from_others(self, cell: tuple[int, int], others: Sequence[OtherRobot]) -> bool:
        """The paper's rule: farther than the maximum sensor range from the nearest other robot."""
        return all(self._dist_mm(cell, o.pose[0], o.pose[1]) > self.sensor_range_mm for o in others)

    def _crowding(self, cell: tuple[int, int], others: Sequence[OtherRobot], pose: Sequence[int]) -> int:
        """Coordinated policy: extra cost near others' targets (strong) and poses (weaker), falling linearly, plus
        a cost per robot that is closer to this frontier than we are (MinPos: leave it to them)."""
        cost = 0
        rt, rp = self.coord_target_radius_mm, self.sensor_range_mm
        mine = self._dist_mm(cell, int(pose[0]), int(pose[1]))
        for o in others:
            if self._dist_mm(cell, o.pose[0], o.pose[1]) < mine:
                cost += self.coord_rank_cost
            if o.target is not None:
                d = self._dist_mm(cell, o.target[0], o.target[1])
                if d < rt:
                    cost += self.coord_target_cost * (rt - d) // rt
            d = self._dist_mm(cell, o.pose[0], o.pose[1])
            if d < rp:
                cost += self.coord_pose_cost * (rp - d) // rp
        return cost

    def _revisit(self, grid: np.ndarray, dist: np.ndarray, here: tuple[int, int]) -> tuple[int, int] | None:
        """No frontier: go and look again at the weakest landmark, from a reachable free cell 2-4 cells away."""
        landmarks = np.argwhere(grid > 0)
        if len(landmarks) == 0:
            return None
        order = np.lexsort((landmarks[:, 1], landmarks[:, 0], grid[grid > 0]))
        free = (grid == 0) & (dist < planner.UNREACHABLE)
        for lr, lc in landmarks[order[:8]]:
            r0, r1 = max(0, lr - 4), min(self.rows, lr + 5)
            c0, c1 = max(0, lc - 4), min(self.cols, lc + 5)
            best = None
            for r in range(r0, r1):
                for c in range(c0, c1):
                    ring = max(abs(r - lr), abs(c - lc))
                    if 2 <= ring <= 4 and free[r, c] and (r, c) != here and (r, c) not in self.blacklist:
                        key = (int(dist[r, c]), r, c)
                        if best is None or key < best:
                            best = key
            if best is not None:
                self._look_at = (int(lr), int(lc))
                return best[1], best[2]
        return None

    def _target_pose(self, cell: tuple[int, int], seen: np.ndarray, grid: np.ndarray) -> tuple[int, int, int]:
        """Stand at the cell centre facing the unknown (frontier) or the landmark to re-check (revisit)."""
        x, y = self.cell_center(*cell)
        r, c = cell
        dx = dy = 0
        if self._target_reason == "revisit" and self._look_at is not None:
            lr, lc = self._look_at
            dx, dy = _sign(lc - c), _sign(r - lr)
        else:
            known = seen.astype(bool) | self.visited
            for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                nr, nc = r + dr, c + dc
                if 0 <= nr < self.rows and 0 <= nc < self.cols and not known[nr, nc]:
                    dx += dc
                    dy -= dr
            dx, dy = _sign(dx), _sign(dy)
        return x, y, _HEADING.get((dx, dy), 0)


def _sign(v: int) -> int:
    return (v > 0) - (v < 0)


# cos/sin * 1024 for 64 sectors of the turn (start-up table; hot path stays integer).
_UNIT = [(round(1024 * math.cos(math.tau * i / 64)), round(1024 * math.sin(math.tau * i / 64))) for i in range(64)]


def unit_vector_1024(theta_bau: int) -> tuple[int, int]:
    """Unit vector scaled by 1024 for a heading, to 1/64 turn."""
    return _UNIT[((int(theta_bau) + 512) // 1024) % 64]

