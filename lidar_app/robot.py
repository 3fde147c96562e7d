"""One LiDAR robot's brain: scan -> lines -> EKF -> map -> exploration command, once per control tick.

`LidarRobot.tick` is what a mission calls: it takes the encoders' report for the step just driven and the scan
taken at the end of it, and returns the next (v, ω). It knows the arena's size and cell (to lay out its map) and
its deployment pose, nothing else about the world. `run_lidar_robot` closes the loop with world.diff_drive and
world.lidar for one robot, for the tests and the measurements in docs/lidar.md; its command line is

    python -m lidar_app.robot --arenas arena1,arena2,arena3 --seeds 5 --minutes 5 [--explore frontier]
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from lidar_app.ekf_slam import EkfParams, EkfSlam, UpdateMode, motion, wrap
from lidar_app.explore import FrontierExplorer, RandomWalk, Strategy, WallTracker, open_side
from lidar_app.lines import SrgParams, extract_lines
from lidar_app.occupancy import OccupancyGrid

if TYPE_CHECKING:  # the closed loop below drives the world's body and sensor; the brain never imports them
    from world.arena import Arena
    from world.lidar import LidarConfig

log = logging.getLogger(__name__)

CONTROL_PERIOD_US = 100_000  # us: one scan and one command every 100 ms (10 Hz, a typical 2D LiDAR)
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

    def map(self) -> np.ndarray:
        """The robot's map as world.score.score_map reads it."""
        return self.grid.scoreable()


def _points(angles: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    ok = np.isfinite(ranges)
    return np.column_stack((ranges[ok] * np.cos(angles[ok]), ranges[ok] * np.sin(angles[ok])))


@dataclass
class RunResult:
    arena: str
    seed: int
    explore: str
    sim_seconds: float
    wall_seconds: float
    mean_pose_error_m: float
    final_pose_error_m: float
    mean_dead_reckoning_error_m: float
    final_dead_reckoning_error_m: float
    mean_heading_error_deg: float
    mean_nees: float
    walls: int
    accuracy_score: int
    blank_map_score: int
    coverage: float
    time_to_cover_s: float | None
    bumps: int
    stalls: int
    distance_m: float

    def as_dict(self) -> dict:
        return asdict(self)


def run_lidar_robot(arena: Arena, seconds: float, seed: int, config: LidarRobotConfig | None = None,
                    lidar_config: LidarConfig | None = None) -> RunResult:
    """One LiDAR robot deployed at the arena's start pose, closed loop for `seconds` of simulated time."""
    from world.diff_drive import DiffDrive
    from world.lidar import Lidar, LidarConfig
    from world.score import score_map

    config = config or LidarRobotConfig()
    lidar = Lidar(arena, lidar_config or LidarConfig(max_range_m=config.sensor_range_m))
    body = DiffDrive(arena, np.random.default_rng([seed, 0]), v_max=config.v_max, omega_max=config.omega_max)
    sensor_rng = np.random.default_rng([seed, 1])
    robot = LidarRobot("L1", arena.rows, arena.cols, arena.cell_m, body.pose, config,
                       np.random.default_rng([seed, 2]), body.noise.sigmas)
    dead = np.array(body.pose)
    start = time.perf_counter()
    ticks = int(round(seconds * 1e6 / CONTROL_PERIOD_US))
    err, dead_err, head_err, nees = [], [], [], []
    time_to_cover = None
    v_odo = w_odo = 0.0
    dt_us = 0
    for k in range(ticks + 1):
        now_us = k * CONTROL_PERIOD_US
        scan = lidar.scan(body.pose, sensor_rng)
        v, w = robot.tick(now_us, v_odo, w_odo, dt_us, scan.angles, scan.ranges)
        truth = np.array(body.pose)
        e = truth - robot.ekf.mu[:3]
        e[2] = wrap(e[2])
        err.append(math.hypot(e[0], e[1]))
        head_err.append(abs(math.degrees(e[2])))
        dead_err.append(math.hypot(*(truth[:2] - dead[:2])))
        cov = robot.ekf.sigma[:3, :3]
        if np.linalg.det(cov) > 0:
            nees.append(float(e @ np.linalg.solve(cov, e)))
        if time_to_cover is None and k % 10 == 0:
            if score_map(robot.map(), arena).coverage >= 1.0:
                time_to_cover = now_us / 1e6
        if k == ticks:
            break
        odo = body.step(CONTROL_PERIOD_US, v, w)
        v_odo, w_odo, dt_us = odo.v, odo.omega, odo.dt_us
        delta, _, _ = motion(dead, v_odo, w_odo, dt_us / 1e6)
        dead = dead + delta
    score = score_map(robot.map(), arena)
    return RunResult(arena.name, seed, str(config.explore), seconds, time.perf_counter() - start,
                     float(np.mean(err)), err[-1], float(np.mean(dead_err)), dead_err[-1],
                     float(np.mean(head_err)), float(np.mean(nees)) if nees else math.nan, robot.ekf.n_walls,
                     score.accuracy_score, score.blank_map_score, score.coverage, time_to_cover, body.bumps,
                     robot.stalls, body.distance_m)


def main(argv: list[str] | None = None) -> int:
    from world.arena import load_arena

    parser = argparse.ArgumentParser(prog="python -m lidar_app.robot", description="One LiDAR robot per arena and "
                                     "seed, closed loop: pose error against dead reckoning, map score.")
    parser.add_argument("--arenas", default="arena1,arena2,arena3")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--minutes", type=float, default=5.0)
    parser.add_argument("--explore", default="frontier", choices=[s.value for s in Strategy])
    parser.add_argument("--update", default=UpdateMode.SUMMED.value, choices=[m.value for m in UpdateMode])
    parser.add_argument("--gate", type=float, default=None, help="Mahalanobis gate (chi2, 2 dof); default off")
    args = parser.parse_args(argv)
    config = LidarRobotConfig(explore=Strategy(args.explore),
                              ekf=EkfParams(update=UpdateMode(args.update), gate_chi2=args.gate))
    print("arena   seed  pose err mean/final (m)  dead reck. mean/final (m)  ratio  NEES  walls  acc/blank  "
          "cover  t_cover(s)  bumps  wall(s)")
    rows = []
    for name in args.arenas.split(","):
        arena = load_arena(name)
        for seed in range(args.seeds):
            r = run_lidar_robot(arena, args.minutes * 60.0, seed, config)
            rows.append(r)
            print(f"{r.arena:7s} {seed:4d}  {r.mean_pose_error_m:8.3f} / {r.final_pose_error_m:6.3f}        "
                  f"{r.mean_dead_reckoning_error_m:8.3f} / {r.final_dead_reckoning_error_m:6.3f}         "
                  f"{r.mean_pose_error_m / max(r.mean_dead_reckoning_error_m, 1e-9):5.2f}  {r.mean_nees:5.1f}  "
                  f"{r.walls:5d}  {r.accuracy_score:4d}/{r.blank_map_score:<4d}  {r.coverage:5.2f}  "
                  f"{'-' if r.time_to_cover_s is None else f'{r.time_to_cover_s:.0f}':>10s}  {r.bumps:5d}  "
                  f"{r.wall_seconds:6.1f}",
                  flush=True)
    for name in args.arenas.split(","):
        sel = [r for r in rows if r.arena == name]
        pe = np.mean([r.mean_pose_error_m for r in sel])
        de = np.mean([r.mean_dead_reckoning_error_m for r in sel])
        covered = sum(r.time_to_cover_s is not None for r in sel)
        print(f"{name}: mean pose error {pe:.3f} m, dead reckoning {de:.3f} m, ratio {pe / de:.2f}, "
              f"coverage {np.mean([r.coverage for r in sel]):.2f}, covered {covered}/{len(sel)}")
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    sys.exit(main())
