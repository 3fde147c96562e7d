"""Exploration (wall tracking, random walk, frontier), the occupancy grid, and one closed-loop LiDAR robot."""

import math

import numpy as np
import pytest

from lidar_app.explore import FrontierExplorer, RandomWalk, WallTracker, front_distance, plan
from lidar_app.occupancy import OccupancyGrid
from lidar_app.robot import LidarRobotConfig
from sim.lidar_mission import run_lidar_robot
from world.arena import load_arena, parse_arena_text
from world.lidar import NOISELESS, Lidar
from world.score import score_map

BOX = """cell_cm: 25
........
........
...WW...
........
.S......
........
"""

ANGLES = np.radians(np.arange(360.0))


def _ranges(front: float, elsewhere: float = 2.0) -> np.ndarray:
    r = np.full(360, elsewhere)
    r[np.abs(((ANGLES + math.pi) % (2 * math.pi)) - math.pi) < math.radians(20)] = front
    return r


def test_wall_tracker_turns_until_not_facing_the_obstacle():
    wt = WallTracker(0.2, 1.0)
    assert wt.command(ANGLES, _ranges(2.0)) == (0.2, 0.0)
    assert wt.command(ANGLES, _ranges(0.2)) == (0.0, 1.0)        # obstacle: turn
    assert wt.command(ANGLES, _ranges(0.4)) == (0.0, 1.0)        # still facing it (under CLEAR_M): keep turning
    assert wt.command(ANGLES, _ranges(1.0)) == (0.2, 0.0)        # clear: drive on
    right = WallTracker(0.2, 1.0, turn_sign=-1)
    assert right.command(ANGLES, _ranges(0.1)) == (0.0, -1.0)


def test_front_distance_sector_and_out_of_range():
    r = np.full(360, np.inf)
    assert front_distance(ANGLES, r) == math.inf
    r[350] = 0.5  # -10 degrees: inside the +-30 degree sector
    r[90] = 0.1   # left: outside it
    assert front_distance(ANGLES, r) == 0.5


def test_random_walk_is_deterministic_per_generator_and_turns_at_walls():
    a = RandomWalk(0.2, 1.0, np.random.default_rng(7))
    b = RandomWalk(0.2, 1.0, np.random.default_rng(7))
    cmds_a = [a.command(ANGLES, _ranges(2.0 if k % 37 else 0.1), 0.1) for k in range(300)]
    cmds_b = [b.command(ANGLES, _ranges(2.0 if k % 37 else 0.1), 0.1) for k in range(300)]
    assert cmds_a == cmds_b
    assert cmds_a[0][0] == 0.0  # k = 0: a wall in front, it turns at once
    turns = {w for v, w in cmds_a if v == 0.0}
    assert turns <= {1.0, -1.0} and len(turns) == 2
    c = RandomWalk(0.2, 1.0, np.random.default_rng(8))
    assert [c.command(ANGLES, _ranges(2.0 if k % 37 else 0.1), 0.1) for k in range(300)] != cmds_a


def test_plan_avoids_walls_and_corner_cutting():
    passable = np.ones((5, 5), dtype=bool)
    passable[1:4, 2] = False
    dist, _ = plan(passable, (2, 0))
    # around the wall's end; the diagonals that would cut past its corners are not allowed
    assert dist[2, 4] == pytest.approx(4 + 2 * math.sqrt(2))
    assert np.isinf(plan(np.eye(3, dtype=bool) | False, (0, 0))[0][1, 1])  # diagonal only through corners


def test_frontier_rule_keeps_away_from_other_robots():
    rows = cols = 10
    seen = np.zeros((rows, cols), dtype=bool)
    seen[:, :5] = True                  # west half known and free: frontiers along column 4
    occupied = np.zeros_like(seen)
    ex = FrontierExplorer(rows, cols, 0.25, 0.2, 1.0, sensor_range_m=1.0)
    pose = (0.625, 1.375, 0.0)          # cell (4, 2)
    ex.command(0.0, pose, occupied, seen, seen, ANGLES, _ranges(2.0))
    assert ex.target == (4, 4)          # the nearest frontier
    ex2 = FrontierExplorer(rows, cols, 0.25, 0.2, 1.0, sensor_range_m=1.0)
    ex2.command(0.0, pose, occupied, seen, seen, ANGLES, _ranges(2.0), others=[(1.125, 1.375)])
    assert ex2.target is not None
    assert math.dist(ex2.centre(ex2.target), (1.125, 1.375)) > 1.0  # the paper's rule
    assert ex2.counters.relaxed == 0


def test_occupancy_grid_marks_hits_and_free_space_and_scores():
    arena = parse_arena_text(BOX, "box.txt")
    lidar = Lidar(arena, NOISELESS)
    grid = OccupancyGrid(arena.rows, arena.cols, arena.cell_m)
    pose = arena.start_pose()
    for _ in range(3):
        grid.integrate(pose, lidar.angles, lidar.true_ranges(pose), NOISELESS.max_range_m)
    occ = grid.occupied()
    assert occ[2, 3] and occ[2, 4]              # the wall cells
    assert occ.sum() == 2                       # nothing else (the border is not a map cell)
    assert grid.free()[4, 1] and not grid.free()[2, 3]
    m = grid.scoreable()
    assert m.dtype == np.uint8 and set(np.unique(m[m > 0]).tolist()) and (m > 0).sum() == 2
    s = score_map(m, arena)
    assert s.coverage == 1.0 and s.accuracy_score == s.accuracy_max


def test_closed_loop_robot_beats_dead_reckoning_and_maps():
    arena = load_arena("arena1")
    runs = [run_lidar_robot(arena, 45.0, seed=seed) for seed in range(4)]
    # one seed's encoders may happen to drift little in 45 s: the filter is judged on the mean over seeds
    pose = sum(r.mean_pose_error_m for r in runs) / len(runs)
    dead = sum(r.mean_dead_reckoning_error_m for r in runs) / len(runs)
    assert pose < dead / 3, (pose, dead)
    for r in runs:
        assert r.distance_m > 2.5 and r.coverage >= 0.8 and r.mean_pose_error_m < 0.05
    assert r.accuracy_score > r.blank_map_score
    a, b = run_lidar_robot(arena, 6.0, seed=3), run_lidar_robot(arena, 6.0, seed=3)
    assert a.mean_pose_error_m == b.mean_pose_error_m and a.distance_m == b.distance_m  # the seed decides


@pytest.mark.parametrize("strategy", ["wall", "random"])
def test_baselines_move_without_hitting_much(strategy):
    r = run_lidar_robot(load_arena("arena2"), 20.0, seed=1, config=LidarRobotConfig(explore=strategy))
    assert r.distance_m > 1.0
    assert r.mean_pose_error_m < 0.05
