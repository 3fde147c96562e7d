"""Seeded region growing (Algorithms 2 and 3): segments against the true walls, and degenerate inputs."""

import math

import numpy as np
import pytest

from lidar_app.lines import Line, SrgParams, extract_lines, fit_line, seed_segment_detection
from world.arena import load_arena, parse_arena_text
from world.lidar import Lidar, LidarConfig
from world.lidar_truth import score_segments, true_walls, visible_walls

ROOM = """cell_cm: 25
............
............
............
............
............
.S..........
............
............
"""


def _world(line: Line, pose):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return tuple((pose[0] + c * p[0] - s * p[1], pose[1] + s * p[0] + c * p[1]) for p in (line.p0, line.p1))


def _precision_recall(arena, poses, rng, params: SrgParams | None = None):
    params = params or SrgParams()
    lidar = Lidar(arena, LidarConfig(range_noise_frac=0.005))
    walls = true_walls(arena)
    total = np.zeros(4, int)
    for pose in poses:
        visible = visible_walls(arena, walls, pose, lidar.true_ranges(pose), lidar.angles, params.p_min)
        segments = [_world(line, pose) for line in extract_lines(lidar.scan(pose, rng).points(), params)]
        total += score_segments(walls, visible, segments, math.radians(2.0), 0.02)
    return total[0] / total[1], total[2] / total[3], total


def _free_poses(arena, rng, n):
    out = []
    while len(out) < n:
        pose = (rng.uniform(0.2, arena.width_m - 0.2), rng.uniform(0.2, arena.height_m - 0.2), rng.uniform(-3, 3))
        if arena.grid[arena.cell_of(pose[0], pose[1])] == 0:
            out.append(pose)
    return out


def test_room_walls_found_precisely():
    arena = parse_arena_text(ROOM, "room.txt")
    rng = np.random.default_rng(0)
    precision, recall, total = _precision_recall(arena, _free_poses(arena, rng, 20), rng)
    assert total[3] >= 60  # 3-4 visible walls per pose
    assert precision >= 0.95, total
    assert recall >= 0.9, total  # misses: far walls seen at grazing incidence, where the δ test fails


# Defaults (P_min 15, L_min 0.30 m) skip single 25 cm cell faces, so their recall counts those as misses;
# P_min 10, L_min 0.20 m finds them, at the cost of short, less precise fits (docs/lidar.md).
ALL_FACES = SrgParams(p_min=10, l_min_m=0.20)


@pytest.mark.parametrize("name", ["arena1", "arena2", "arena3"])
def test_builtin_arenas_precision_and_recall(name):
    arena = load_arena(name)
    rng = np.random.default_rng(1)
    poses = _free_poses(arena, rng, 15)
    precision, recall, total = _precision_recall(arena, poses, rng)
    assert precision >= 0.95, total
    assert recall >= 0.65, total
    precision, recall, total = _precision_recall(arena, poses, rng, ALL_FACES)
    assert precision >= 0.85, total
    assert recall >= 0.8, total


def test_collinear_points_give_one_exact_line():
    # points along y = 1 - x*tan(10°) ... as seen from the origin, in ray order
    alpha_true, r_true = math.radians(80.0), 1.2
    angles = np.radians(np.arange(40, 120, 1.0))
    rho = r_true / np.cos(angles - alpha_true)
    pts = np.column_stack((rho * np.cos(angles), rho * np.sin(angles)))
    lines = extract_lines(pts)
    assert len(lines) == 1
    (line,) = lines
    assert line.r == pytest.approx(r_true, abs=1e-9)
    assert line.alpha == pytest.approx(alpha_true, abs=1e-9)
    assert (line.first, line.last) == (0, len(pts) - 1)
    assert line.p0 == pytest.approx(tuple(pts[0]), abs=1e-9) and line.p1 == pytest.approx(tuple(pts[-1]), abs=1e-9)


def test_degenerate_inputs():
    assert extract_lines(np.zeros((0, 2))) == []
    assert extract_lines(np.array([[1.0, 0.0]] * 3)) == []          # fewer than P_min
    assert extract_lines(np.array([[1.0, 0.5]] * 30)) == []         # one point repeated: zero length
    arena = parse_arena_text(ROOM, "room.txt")
    far = Lidar(arena, LidarConfig(max_range_m=0.1)).scan((1.5, 1.0, 0.0), np.random.default_rng(0))
    assert not far.valid.any()
    assert extract_lines(far.points()) == []                        # every ray out of range
    rng = np.random.default_rng(4)
    assert extract_lines(rng.uniform(-2, 2, (200, 2))) == []        # scattered points


def test_two_walls_meeting_at_a_corner_are_two_lines():
    # a corner at (1, 1): the wall x = 1 for y < 1 and the wall y = 1 for x < 1, seen from the origin
    angles = np.radians(np.arange(-30.0, 120.0, 1.0))
    rho = np.where(angles < math.pi / 4, 1.0 / np.cos(angles), 1.0 / np.sin(np.maximum(angles, 0.5)))
    pts = np.column_stack((rho * np.cos(angles), rho * np.sin(angles)))
    lines = extract_lines(pts)
    assert len(lines) == 2
    assert sorted(round(math.degrees(line.alpha)) for line in lines) == [0, 90]
    assert all(line.r == pytest.approx(1.0, abs=0.01) for line in lines)


def test_seed_rejects_points_off_their_predicted_position():
    # two parallel walls at the same angle, interleaved: each point fits *a* line within ε but not its ray's
    pts = np.array([[1.0, y] for y in np.linspace(-0.3, 0.3, 30)])
    assert seed_segment_detection(pts, 0, SrgParams()) == (0, 5)
    jumpy = pts.copy()
    jumpy[2] = pts[2] * 1.3  # on the same ray as before, 30 % further: off its predicted point
    params = SrgParams(epsilon_m=1.0)     # so only the δ test can reject it
    seed = seed_segment_detection(jumpy, 0, params)
    assert seed is not None and seed[0] > 2


def test_fit_line_is_orthogonal_not_vertical_least_squares():
    # a vertical wall x = 2: ordinary y-on-x least squares is undefined here, the orthogonal fit is exact
    pts = np.column_stack((np.full(10, 2.0), np.linspace(-1, 1, 10)))
    r, alpha = fit_line(pts)
    assert r == pytest.approx(2.0) and alpha == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("params", [SrgParams(), SrgParams(p_min=10, l_min_m=0.2), SrgParams(max_gap_m=0.1)])
def test_compiled_kernel_returns_what_the_plain_python_algorithms_return(params):
    """`extract_lines` (lidar_app.srg_kernel, compiled) against `extract_lines_reference` (Algorithms 2 and 3 step
    by step in Python): the same segments, exactly, on noisy scans from random poses of every built-in arena."""
    from lidar_app.lines import extract_lines_reference

    found = 0
    for name in ("arena1", "arena2", "arena3"):
        arena = load_arena(name)
        lidar = Lidar(arena, LidarConfig())
        rng = np.random.default_rng(7)
        for _ in range(15):
            pose = (rng.uniform(0.3, arena.width_m - 0.3), rng.uniform(0.3, arena.height_m - 0.3),
                    rng.uniform(-math.pi, math.pi))
            points = lidar.scan(pose, rng).points()
            expected = extract_lines_reference(points, params)
            assert extract_lines(points, params) == expected
            found += len(expected)
    assert found > 50
