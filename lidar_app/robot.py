"""One LiDAR robot's brain: scan -> lines -> EKF -> map -> exploration command, once per control tick.

`LidarRobot.tick` is what a mission calls: it takes the encoders' report for the step just driven and the scan
taken at the end of it, and returns the next (v, ω). It knows the arena's size and cell (to lay out its map) and
its deployment pose, nothing else about the world. The loops that drive it with a simulated body and sensor are
in `sim.lidar_mission` (one robot for the measurements in docs/lidar.md, or a team in the humanoids' mission).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from lidar_app.ekf_slam import EkfParams, EkfSlam
from lidar_app.explore import FrontierExplorer, RandomWalk, Strategy, WallTracker, open_side
from lidar_app.lines import SrgParams, extract_lines
from lidar_app.occupancy import OccupancyGrid
from lidar_app.team import Segment, TeamWalls, oriented, rasterise

if TYPE_CHECKING:  # the closed loop below drives the world's body and sensor; the brain never imports them
    pass

log = logging.getLogger(__name__)

CONTROL_PERIOD_US = 100_000  # us: one scan and one command every 100 ms (10 Hz, a typical 2D LiDAR)
TEAM_LEVEL = 64              # map value of a cell only a teammate's wall says is occupied (own evidence: 1..255)
STALL_FRAC = 0.3             # the wheels did less than this of the commanded speed: stalled against something
UNSTICK_S = 0.6              # s: then turn on the spot towards the open side this long


@dataclass(frozen=True)
class LidarRobotConfig:
    explore: Strategy = Strategy.FRONTIER
    srg: SrgParams = field(default_factory=SrgParams)
    ekf: EkfParams = field(default_factory=EkfParams)
    v_max: float = 0.20
    omega_max: float = 1.5
    sensor_range_m: float = 3.0


class LidarRobot:
    def __init__(self, name: str, rows: int, cols: int, cell_m: float, start_pose: Sequence[float],
                 config: LidarRobotConfig, rng: np.random.Generator,
                 odometry_sigmas: Callable[[float, float], tuple[float, float]] | None = None) -> None:
        """`rng` is this robot's own stream (the random walk draws from it); `odometry_sigmas(v, ω)` is the
        encoders' noise model the EKF trusts (world.diff_drive.OdometryNoise.sigmas for the simulated body)."""
        self.name = name
        self.config = config
        self.ekf = EkfSlam(start_pose, config.ekf, odometry_sigmas)
        self.grid = OccupancyGrid(rows, cols, cell_m)
        self.strategy = Strategy(config.explore)
        self.wall = WallTracker(config.v_max, config.omega_max)
        self.random = RandomWalk(config.v_max, config.omega_max, rng)
        self.frontier = FrontierExplorer(rows, cols, cell_m, config.v_max, config.omega_max, config.sensor_range_m)
        self.team = TeamWalls(config.ekf.assoc_dist_m, config.ekf.assoc_angle_rad)
        self._team_cells: np.ndarray | None = None  # teammates' walls rasterised, refreshed when they change
        self.lines_seen = 0
        self.stalls = 0
        self._last_v = 0.0
        self._unstick_s = 0.0
        self._unstick_sign = 1

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.ekf.pose

    def tick(self, now_us: int, v_odo: float, w_odo: float, dt_us: int, angles: np.ndarray, ranges: np.ndarray,
             others: Sequence[tuple[float, float]] = ()) -> tuple[float, float]:
        """The encoders' (v, ω) over the last dt_us, the scan taken now (angles relative to the heading, ranges
        in m, inf = no return) and the other robots' positions -> the command (v, ω) for the next step."""
        if dt_us > 0:
            self.ekf.predict(v_odo, w_odo, dt_us / 1e6)
        points = _points(angles, ranges)
        lines = extract_lines(points, self.config.srg)
        self.lines_seen += len(lines)
        self.ekf.observe(lines)
        self.grid.integrate(self.ekf.pose, angles, ranges, self.config.sensor_range_m)
        dt = dt_us / 1e6 if dt_us > 0 else CONTROL_PERIOD_US / 1e6
        if self._last_v > 0 and v_odo < STALL_FRAC * self._last_v and self._unstick_s <= 0:
            # scraping a corner the front sector did not see: turn away from it before going on
            self.stalls += 1
            self._unstick_s = UNSTICK_S
            self._unstick_sign = open_side(angles, ranges)
            self.frontier.bumped()
        if self._unstick_s > 0:
            self._unstick_s -= dt
            command = (0.0, self._unstick_sign * self.config.omega_max)
        elif self.strategy is Strategy.WALL:
            command = self.wall.command(angles, ranges)
        elif self.strategy is Strategy.RANDOM:
            command = self.random.command(angles, ranges, dt)
        else:
            command = self.frontier.command(now_us / 1e6, self.ekf.pose, self.grid.occupied(), self.grid.seen,
                                            self.grid.free(), angles, ranges, others)
        self._last_v = command[0]
        return command

    def own_segments(self) -> list[Segment]:
        """Every stretch of every wall in the EKF, world frame, obstacle on the right (what the robot shares)."""
        return [oriented(*self.ekf.wall(j), a, b) for j in range(self.ekf.n_walls)
                for a, b in self.ekf.extents[j].stretches]

    def receive(self, sender: int, segments: Sequence[Segment]) -> None:
        """A teammate's walls (same world frame: sequential deployment from one start cell), merged."""
        before = len(self.team.walls), self.team.extended
        self.team.merge(sender, segments, [self.ekf.wall(j) for j in range(self.ekf.n_walls)])
        if (len(self.team.walls), self.team.extended) != before:
            self._team_cells = None

    def map(self) -> np.ndarray:
        """The robot's map as world.score.score_map reads it: its own occupancy evidence, plus the teammates'
        walls in cells its own scans have not seen free."""
        own = self.grid.scoreable()
        if not self.team.walls:
            return own
        if self._team_cells is None:
            self._team_cells = rasterise(self.team.segments(), self.grid.rows, self.grid.cols, self.grid.cell_m)
        add = self._team_cells & (own == 0) & ~self.grid.free()
        return np.where(add, np.uint8(TEAM_LEVEL), own).astype(np.uint8)


def _points(angles: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    ok = np.isfinite(ranges)
    return np.column_stack((ranges[ok] * np.cos(angles[ok]), ranges[ok] * np.sin(angles[ok])))
