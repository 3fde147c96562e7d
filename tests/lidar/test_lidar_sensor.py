"""The LiDAR sensor: exact hits, out-of-range returns, gates, noise statistics, and agreement with Algorithm 1."""

import math

import numpy as np
import pytest

from world.arena import parse_arena_text
from world.lidar import NOISELESS, Lidar, LidarConfig, scan_stepping

ROOM = """cell_cm: 25
..........
..........
....W.....
..........
.S......G.
..........
"""


@pytest.fixture
def room():
    return parse_arena_text(ROOM, "room.txt")


def test_ray_hits_wall_at_right_distance(room):
    # From (0.6, 0.4) facing east: the gate cell (row 4, col 8) starts at x = 2.0; the border west at x = 0.
    lidar = Lidar(room, NOISELESS)
    pose = (0.6, 0.4, 0.0)
    r = lidar.true_ranges(pose, np.array([0.0, math.pi, math.pi / 2, -math.pi / 2]))
    assert r[0] == pytest.approx(2.0 - 0.6, abs=1e-9)
    assert r[1] == pytest.approx(0.6, abs=1e-9)
    assert r[2] == pytest.approx(room.height_m - 0.4, abs=1e-9)
    assert r[3] == pytest.approx(0.4, abs=1e-9)
    # an oblique ray to the wall cell (row 2, col 4): its south face is y = 0.75, x in [1.0, 1.25)
    a = math.atan2(0.75 - 0.4, 1.1 - 0.6)
    hit = lidar.true_ranges(pose, np.array([a]))[0]
    assert hit == pytest.approx(math.hypot(0.5, 0.35), abs=1e-9)


def test_gates_can_be_transparent(room):
    pose = (0.6, 0.4, 0.0)
    blocked = Lidar(room, NOISELESS).true_ranges(pose, np.array([0.0]))[0]
    seen_through = Lidar(room, LidarConfig(range_noise_frac=0.0, gates_block=False)).true_ranges(pose,
                                                                                                 np.array([0.0]))[0]
    assert blocked == pytest.approx(1.4)
    assert seen_through == pytest.approx(room.width_m - 0.6)


def test_out_of_range_is_inf_and_never_noised(room):
    cfg = LidarConfig(max_range_m=1.0, range_noise_frac=0.05)
    lidar = Lidar(room, cfg)
    scan = lidar.scan((1.25, 0.75, 0.0), np.random.default_rng(3))
    truth = Lidar(room, LidarConfig(max_range_m=10.0, range_noise_frac=0.0)).true_ranges((1.25, 0.75, 0.0))
    far = truth > 1.0
    assert far.any() and (~far).any()
    assert np.all(np.isinf(scan.ranges[far]))
    assert np.all(np.isfinite(scan.ranges[~far]))
    assert np.array_equal(scan.valid, ~far)
    assert len(scan.points()) == int((~far).sum())


def test_noise_statistics_match_config(room):
    frac = 0.01
    lidar = Lidar(room, LidarConfig(range_noise_frac=frac))
    pose = (0.6, 0.4, 0.3)
    truth = lidar.true_ranges(pose)
    rng = np.random.default_rng(11)
    z = np.array([(lidar.scan(pose, rng).ranges - truth) / (frac * truth) for _ in range(200)])
    z = z[:, np.isfinite(truth)].ravel()
    assert abs(z.mean()) < 0.02
    assert z.std() == pytest.approx(1.0, abs=0.02)


def test_same_generator_same_scan_and_angles_quantised(room):
    cfg = LidarConfig(angle_jitter_rad=0.01)
    lidar = Lidar(room, cfg)
    a = lidar.scan((0.6, 0.4, 0.3), np.random.default_rng(5))
    b = lidar.scan((0.6, 0.4, 0.3), np.random.default_rng(5))
    assert np.array_equal(a.ranges, b.ranges)
    assert np.array_equal(a.angles, np.arange(360) * (2 * math.pi / 360))  # reported at nominal angles
    # the jitter does move the ranges
    assert not np.allclose(a.ranges, lidar.true_ranges((0.6, 0.4, 0.3)))


def test_vectorised_matches_algorithm_1_within_a_step():
    arena = parse_arena_text(ROOM.replace("..........\n.S", "..WW......\n.S", 1), "room2.txt")
    lidar = Lidar(arena, NOISELESS)
    rng = np.random.default_rng(2)
    step = 0.01
    for _ in range(4):
        while True:
            pose = (rng.uniform(0.1, arena.width_m - 0.1), rng.uniform(0.1, arena.height_m - 0.1), rng.uniform(-3, 3))
            if arena.grid[arena.cell_of(pose[0], pose[1])] == 0:
                break
        exact = lidar.true_ranges(pose)
        stepped = scan_stepping(arena, pose, 360, NOISELESS.max_range_m, step)
        both = np.isfinite(exact) & np.isfinite(stepped)
        # The stepping loop can only hit later than the exact ray, by less than one step -- except where the
        # ray only grazes a cell corner for less than a step, which the loop jumps over.
        diff = stepped[both] - exact[both]
        assert np.all(diff > -1e-9)
        late = diff > step + 1e-9
        assert late.mean() < 0.03
        angles = lidar.angles[both][late] + pose[2]
        for d, a in zip(exact[both][late], angles, strict=True):
            x, y = pose[0] + (d + step) * math.cos(a), pose[1] + (d + step) * math.sin(a)
            cell = arena.cell_of(x, y)
            assert cell is not None and arena.grid[cell] == 0  # a graze: a step on, the ray is out again
        # rays that the loop says reach nothing within range: the exact ray reaches nothing either, or grazes
        assert np.all(np.isfinite(exact) | ~np.isfinite(stepped))
