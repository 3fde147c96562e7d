"""The differential-drive body: exact kinematics (ω = 0 included), caps, walls, odometry noise."""

import math

import numpy as np
import pytest

from world.arena import load_arena, parse_arena_text
from world.diff_drive import NO_ODOMETRY_NOISE, DiffDrive, OdometryNoise, arc

OPEN = """cell_cm: 25
........
........
.S......
........
"""


def test_straight_line_when_omega_is_zero():
    arena = parse_arena_text(OPEN, "open.txt")
    bot = DiffDrive(arena, np.random.default_rng(0), (0.375, 0.5, 0.0), noise=NO_ODOMETRY_NOISE)
    for _ in range(50):
        odo = bot.step(20_000, 0.15, 0.0)
    assert bot.pose[0] == pytest.approx(0.375 + 0.15 * 1.0, abs=1e-12)
    assert bot.pose[1] == pytest.approx(0.5, abs=1e-12)
    assert bot.pose[2] == 0.0
    assert odo.v == pytest.approx(0.15) and odo.omega == 0.0 and not odo.bumped


def test_arc_matches_circle_and_tends_to_the_line():
    x, y, th = arc((0.0, 0.0, 0.0), 0.2, 0.5, math.pi / 0.5)  # half a circle of radius 0.4
    assert (x, y, th) == pytest.approx((0.0, 0.8, math.pi), abs=1e-12)
    near = arc((1.0, 2.0, 0.7), 0.2, 1e-7, 1.0)
    line = arc((1.0, 2.0, 0.7), 0.2, 0.0, 1.0)
    assert near == pytest.approx(line, abs=1e-6)


def test_speed_caps():
    arena = parse_arena_text(OPEN, "open.txt")
    bot = DiffDrive(arena, np.random.default_rng(0), (0.375, 0.5, 0.0), v_max=0.1, omega_max=0.5,
                    noise=NO_ODOMETRY_NOISE)
    odo = bot.step(100_000, 5.0, -9.0)
    assert odo.v == pytest.approx(0.1) and odo.omega == pytest.approx(-0.5)
    assert bot.cap(-1.0, 9.0) == (0.0, 0.5)


def test_stops_at_walls_and_border_never_passes():
    arena = load_arena("arena1")
    rng = np.random.default_rng(4)
    bot = DiffDrive(arena, rng)
    free_cells = [(r, c) for r in range(arena.rows) for c in range(arena.cols) if arena.grid[r, c] == 0]
    for i in range(3000):
        bot.step(50_000, 0.2, rng.uniform(-1.5, 1.5) if i % 20 else 0.0)
        x, y, _ = bot.pose
        assert not bot.collides(x, y)
        assert arena.cell_of(x, y) in free_cells
    assert bot.bumps > 0


def test_head_on_wall_stops_within_a_millimetre():
    arena = parse_arena_text(OPEN.replace(".S......", ".S....W."), "wall.txt")
    bot = DiffDrive(arena, np.random.default_rng(0), (0.375, 0.375, 0.0), radius_m=0.07, noise=NO_ODOMETRY_NOISE)
    bumped = False
    for _ in range(200):
        bumped |= bot.step(50_000, 0.2, 0.0).bumped
    assert bumped
    assert bot.pose[0] == pytest.approx(1.5 - 0.07, abs=1e-3)
    assert bot.pose[0] < 1.5 - 0.07


def test_odometry_noise_statistics_and_determinism():
    arena = parse_arena_text(OPEN, "open.txt")
    noise = OdometryNoise(v_frac=0.1, v_floor=0.0, w_frac=0.0, w_per_v=0.0, w_floor=0.05)
    vs, ws = [], []
    bot = DiffDrive(arena, np.random.default_rng(9), (0.9, 0.5, 0.0), noise=noise)
    for _ in range(4000):
        odo = bot.step(1_000, 0.1, 0.0)
        vs.append(odo.v)
        ws.append(odo.omega)
        bot.pose = (0.9, 0.5, 0.0)
    assert np.mean(vs) == pytest.approx(0.1, abs=0.001)
    assert np.std(vs) == pytest.approx(0.01, rel=0.05)
    assert np.std(ws) == pytest.approx(0.05, rel=0.05)
    a = DiffDrive(arena, np.random.default_rng(1), (0.9, 0.5, 0.0), noise=noise).step(10_000, 0.1, 0.2)
    b = DiffDrive(arena, np.random.default_rng(1), (0.9, 0.5, 0.0), noise=noise).step(10_000, 0.1, 0.2)
    assert a == b


def test_deploys_at_start_pose():
    arena = load_arena("arena2")
    bot = DiffDrive(arena, np.random.default_rng(0))
    assert bot.pose == pytest.approx(arena.start_pose())


def test_two_discs_driving_at_each_other_stop_touching_and_may_part():
    arena = parse_arena_text(OPEN, "open.txt")
    a = DiffDrive(arena, np.random.default_rng(0), (0.5, 0.5, 0.0), noise=NO_ODOMETRY_NOISE)
    b = DiffDrive(arena, np.random.default_rng(1), (1.5, 0.5, math.pi), noise=NO_ODOMETRY_NOISE)
    for _ in range(60):  # 0.2 m/s each for 6 s: without the rule they would cross at x = 1
        a.step(100_000, 0.2, 0.0, [b.pose[:2]])
        b.step(100_000, 0.2, 0.0, [a.pose[:2]])
    gap = math.dist(a.pose[:2], b.pose[:2])
    assert 2 * a.radius_m - 1e-3 <= gap <= 2 * a.radius_m + 0.01, gap
    assert a.bumps > 0 and b.bumps > 0
    assert a.pose[0] < b.pose[0], "they did not pass through each other"
    # moving apart is free: turned round, a drives away at full speed
    a.pose = (a.pose[0], a.pose[1], math.pi)
    odo = a.step(100_000, 0.2, 0.0, [b.pose[:2]])
    assert not odo.bumped and odo.v == pytest.approx(0.2)
    # without the others the same step is not cut short (walls alone)
    c = DiffDrive(arena, np.random.default_rng(2), (0.5, 0.5, 0.0), noise=NO_ODOMETRY_NOISE)
    assert not c.step(100_000, 0.2, 0.0).bumped
