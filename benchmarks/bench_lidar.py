"""LiDAR robot speed: one 360-ray scan, vectorised against the dissertation's O(d·r) stepping loop (Algorithm 1) on
the same scan, and the robot's per-tick work (line extraction, EKF, the whole brain).

The first row's reference is the stepping loop measured in the same run (ratio = how many times faster the
vectorised scan is); the per-tick rows are compared with the 100 ms control period a tick has to fit in (ratio =
how many times faster than real time one robot's part runs); the compiled line extraction is also compared with
its plain-Python reference. The last row is a whole mission, the issue's yardstick: two LiDAR robots (radios on,
sharing walls) for 5 simulated minutes on arena1, one run timed against the wall clock, reference real time
(ratio = how many times faster than real time; `maslam run --robot lidar --agents 2 --minutes 5 --no-video`
runs the same mission). tests/lidar/test_lidar_sensor.py checks that both scans agree within one step.
"""

from __future__ import annotations

import time

import numpy as np

from lidar_app.ekf_slam import EkfSlam
from lidar_app.lines import extract_lines, extract_lines_reference
from lidar_app.robot import CONTROL_PERIOD_US, LidarRobot, LidarRobotConfig
from sim.lidar_mission import LidarMission
from world.arena import load_arena
from world.lidar import Lidar, LidarConfig, scan_stepping

MISSION_MINUTES = 5.0

POSE = (1.4, 1.6, 0.3)  # a free cell of arena1 with walls, gates and the border in range


def _best_us(fn, repeats: int, inner: int = 1) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        best = min(best, (time.perf_counter() - start) / inner)
    return best * 1e6


def run() -> list[dict]:
    arena = load_arena("arena1")
    cfg = LidarConfig()
    lidar = Lidar(arena, cfg)
    rng = np.random.default_rng(0)
    vec_us = _best_us(lambda: lidar.scan(POSE, rng), repeats=5, inner=200)
    loop_us = _best_us(lambda: scan_stepping(arena, POSE, cfg.num_rays, cfg.max_range_m), repeats=3)
    scan = lidar.scan(POSE, np.random.default_rng(1))
    points = scan.points()
    lines_us = _best_us(lambda: extract_lines(points), repeats=5, inner=20)
    lines_py_us = _best_us(lambda: extract_lines_reference(points), repeats=3, inner=5)
    lines = extract_lines(points)

    def ekf_step() -> None:
        ekf = EkfSlam(POSE)
        ekf.observe(lines)  # first sight: every wall new
        for _ in range(10):
            ekf.predict(0.2, 0.1, 0.1)
            ekf.observe(lines)

    ekf_us = _best_us(ekf_step, repeats=3, inner=5) / 11
    robot = LidarRobot("b", arena.rows, arena.cols, arena.cell_m, arena.start_pose(), LidarRobotConfig(),
                       np.random.default_rng(2))
    start_scan = lidar.scan(arena.start_pose(), np.random.default_rng(3))
    t = [0]

    def tick() -> None:
        t[0] += CONTROL_PERIOD_US
        robot.tick(t[0], 0.0, 0.0, CONTROL_PERIOD_US, start_scan.angles, start_scan.ranges)

    tick_us = _best_us(tick, repeats=3, inner=20)
    period = float(CONTROL_PERIOD_US)
    started = time.perf_counter()
    LidarMission(arena, agents=2, minutes=MISSION_MINUTES, seed=0).run()
    mission_s = time.perf_counter() - started
    real_s = MISSION_MINUTES * 60.0
    return [
        {"name": "lidar scan, compiled grid traversal (360 rays, 3 m)", "value": round(vec_us, 1), "unit": "us",
         "reference": round(loop_us, 1), "ratio": round(loop_us / vec_us, 1)},
        {"name": "lidar scan, Algorithm 1 stepping loop (1 cm steps)", "value": round(loop_us, 1), "unit": "us",
         "reference": period, "ratio": round(period / loop_us, 2)},
        {"name": "lines.extract_lines per scan (compiled)", "value": round(lines_us, 1), "unit": "us",
         "reference": period, "ratio": round(period / lines_us, 1)},
        {"name": "  against extract_lines_reference (plain Python)", "value": round(lines_us, 1), "unit": "us",
         "reference": round(lines_py_us, 1), "ratio": round(lines_py_us / lines_us, 1)},
        {"name": f"ekf predict + observe ({len(lines)} lines)", "value": round(ekf_us, 1), "unit": "us",
         "reference": period, "ratio": round(period / ekf_us, 1)},
        {"name": "LidarRobot.tick (lines, EKF, map, frontier)", "value": round(tick_us, 1), "unit": "us",
         "reference": period, "ratio": round(period / tick_us, 1)},
        {"name": "mission: 2 LiDAR robots, 5 sim min, arena1 (wall)", "value": round(mission_s, 2), "unit": "s",
         "reference": real_s, "ratio": round(real_s / mission_s, 1)},
    ]


if __name__ == "__main__":
    for row in run():
        print(row)
