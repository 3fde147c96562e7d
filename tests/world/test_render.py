"""The renderer draws what the camera model says: walls where the row/column mapping puts them, classes in their
colours, deterministic per seed."""

import math
import types

import numpy as np
import pytest

from world import render as R


def grid_arena(cells=()):
    g = np.zeros((16, 16), np.uint8)
    for r, c, k in cells:
        g[r, c] = k
    return types.SimpleNamespace(grid=g, cell_m=0.25)


def wall_line_arena(col=8, kind=R.WALL):
    g = np.zeros((16, 16), np.uint8)
    g[2:14, col] = kind
    return types.SimpleNamespace(grid=g, cell_m=0.25)


POSE_PITCH = math.radians(20)


@pytest.mark.parametrize("dist", [0.5, 1.0, 1.5])
def test_wall_contact_row_matches_camera_model(dist):
    arena = wall_line_arena()  # wall face at x = 2.0 m
    frame = R.render(arena, (2.0 - dist, 2.0, 0.32, 0.0, POSE_PITCH, 0.0), [], None)
    cam = R.DEFAULT_CAMERA
    expected = cam.row_of(dist, 0.0)
    centre_col = frame[:, 87, :].astype(int)
    dark = np.nonzero(centre_col.sum(axis=1) < 3 * 60)[0]
    assert dark.size > 0
    assert abs(int(dark.max()) - expected) <= 1.0


def test_wall_at_bearing_appears_at_model_column():
    arena = grid_arena([(7, 12, R.WALL)])  # one wall cell, centre (3.125, 2.125)
    x, y = 1.5, 1.5
    bearing = math.atan2(2.125 - y, 3.125 - x)
    yaw = bearing - math.radians(15)  # put it 15 deg left of the axis
    frame = R.render(arena, (x, y, 0.32, yaw, POSE_PITCH, 0.0), [], None)
    dark_cols = np.nonzero((frame.astype(int).sum(axis=2) < 180).any(axis=0))[0]
    col_pred = R.DEFAULT_CAMERA.column_of_bearing(math.radians(15))
    assert dark_cols.min() <= col_pred <= dark_cols.max()
    assert abs((dark_cols.min() + dark_cols.max()) / 2 - col_pred) < 8


def test_gate_light_border_neutral_robot_coloured():
    arena = wall_line_arena(kind=R.GATE)
    frame = R.render(arena, (1.0, 2.0, 0.32, 0.0, POSE_PITCH, 0.0), [(1.6, 2.0, R.ROBOT_COLOURS_BGR[0])], None)
    px = {tuple(int(v) for v in frame[r, c]) for r in range(144) for c in range(0, 176, 4)}
    assert R.GATE_BGR in px and R.ROBOT_COLOURS_BGR[0] in px
    assert R.WALL_BGR not in px
    # looking at the empty south border
    frame2 = R.render(grid_arena(), (2.0, 1.0, 0.32, -math.pi / 2, POSE_PITCH, 0.0), [], None)
    assert tuple(int(v) for v in frame2[60, 88]) == R.BORDER_BGR


def test_gate_shows_what_is_behind_below_the_lintel():
    g = np.zeros((16, 16), np.uint8)
    g[2:14, 8] = R.GATE
    g[2:14, 9] = R.WALL  # 0.75 m: its floor contact shows under the lintel of the gate at 0.5 m
    arena = types.SimpleNamespace(grid=g, cell_m=0.25)
    frame = R.render(arena, (1.5, 2.0, 0.32, 0.0, POSE_PITCH, 0.0), [], None)
    col = [tuple(int(v) for v in frame[r, 88]) for r in range(144)]
    assert R.WALL_BGR in col and R.GATE_BGR in col
    assert max(i for i, c in enumerate(col) if c == R.WALL_BGR) > max(i for i, c in enumerate(col) if c == R.GATE_BGR)


def test_same_seed_same_frame_and_noise_varies():
    arena = wall_line_arena()
    pose = (1.0, 2.0, 0.32, 0.1, POSE_PITCH, 0.02)
    a = R.render(arena, pose, [], np.random.default_rng(5), blur=0.5)
    b = R.render(arena, pose, [], np.random.default_rng(5), blur=0.5)
    c = R.render(arena, pose, [], np.random.default_rng(6), blur=0.5)
    assert a.dtype == np.uint8 and a.shape == (144, 176, 3)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_blur_softens_edges():
    arena = wall_line_arena()
    pose = (1.0, 2.0, 0.32, 0.0, POSE_PITCH, 0.0)
    sharp = R.render(arena, pose, [], None).astype(int)
    blurred = R.render(arena, pose, [], None, blur=1.0).astype(int)
    assert np.abs(np.diff(blurred[:, 88, 1])).max() < np.abs(np.diff(sharp[:, 88, 1])).max()


def test_bad_pose_is_a_clear_error():
    with pytest.raises(ValueError, match="camera_pose"):
        R.render(grid_arena(), (1.0, 2.0, 0.32), [], None)
    with pytest.raises(ValueError, match="finite"):
        R.render(grid_arena(), (1.0, float("nan"), 0.32, 0, 0, 0), [], None)


def test_camera_intrinsics_from_fov():
    cam = R.CameraModel()
    assert cam.width == 176 and cam.height == 144
    assert abs(2 * math.degrees(math.atan(88 / cam.focal_px)) - 52.0) < 1e-9
    assert abs(cam.row_of(cam.ground_forward_of_row(100.0), 0.0) - 100.0) < 1e-9


def _stepping_walk(grid, cell, x, y, angle, max_steps):
    """One ray, one cell at a time (the Amanatides-Woo definition): [(kind, entry, exit)] up to the border."""
    rows, cols = grid.shape
    gx, gy = x / cell, (rows * cell - y) / cell
    c, r = math.floor(gx), math.floor(gy)
    dx, dy = math.cos(angle), -math.sin(angle)
    t_dc = abs(1.0 / dx) if dx != 0 else math.inf
    t_dr = abs(1.0 / dy) if dy != 0 else math.inf
    fc, fr = gx - c, gy - r
    t_c = (1.0 - fc) * t_dc if dx > 0 else (math.nan if fc == 0 and math.isinf(t_dc) else fc * t_dc)
    t_r = (1.0 - fr) * t_dr if dy > 0 else (math.nan if fr == 0 and math.isinf(t_dr) else fr * t_dr)
    hits, t_now = [], 0.0
    for _ in range(max_steps):
        inside = 0 <= r < rows and 0 <= c < cols
        kind = int(grid[r, c]) if inside else R.BORDER
        t_next = math.nan if math.isnan(t_c) or math.isnan(t_r) else min(t_c, t_r)
        if kind != R.FREE:
            hits.append((kind, t_now * cell, (t_now + 1.0 if kind == R.BORDER else t_next) * cell))
        if kind == R.BORDER:
            return hits
        if t_c < t_r:
            c, t_c = c + (1 if dx > 0 else -1), t_c + t_dc
        else:
            r, t_r = r + (1 if dy > 0 else -1), t_r + t_dr
        t_now = t_next
    return hits


@pytest.mark.parametrize("camera,on_line", [(R.DEFAULT_CAMERA, False), (R.CameraModel(width=175, height=143), True)])
def test_ray_walk_visits_the_cells_a_stepping_walk_visits_with_the_same_distances(camera, on_line):
    from world.arena_gen import generate

    arena = generate(5)
    grid, cell = np.asarray(arena.grid), arena.cell_m
    rows = grid.shape[0]
    rng = np.random.default_rng(11)
    bearings = camera.column_bearings()
    for k in range(12):
        r, c = np.argwhere(grid == R.FREE)[rng.integers(int((grid == R.FREE).sum()))]
        x, y = (c + rng.uniform(0.05, 0.95)) * cell, (rows - r - rng.uniform(0.05, 0.95)) * cell
        yaw = rng.uniform(-math.pi, math.pi)
        if on_line:  # the centre column's ray lies on a grid line (0 * inf in the stepping walk)
            x, y, yaw = float(c * cell), float((rows - r) * cell), (0.0, math.pi / 2, -math.pi, 0.0)[k % 4]
        kinds, d_in, d_out = R._cast_columns(grid, cell, x, y, yaw + bearings, sum(grid.shape) + 4)
        for u in range(camera.width):
            want = _stepping_walk(grid, cell, x, y, float(yaw + bearings[u]), sum(grid.shape) + 4)
            seen = np.nonzero(kinds[:, u] != R.FREE)[0]
            got = [(int(kinds[s, u]), float(d_in[s, u]), float(d_out[s, u])) for s in seen]
            assert len(got) == len(want), (k, u)
            for g, w in zip(got, want, strict=True):  # kinds and distances equal (NaN where the walk has no time)
                assert all(a == b or math.isnan(a) and math.isnan(b) for a, b in zip(g, w, strict=True)), (k, u)


def test_painter_shows_the_nearest_layer_covering_each_row():
    rng = np.random.default_rng(4)
    layers, width, height = 7, 40, 60
    lo = rng.integers(0, height + 1, (layers, width)).astype(np.uint8)
    hi = rng.integers(0, height + 1, (layers, width)).astype(np.uint8)
    n_pal = 9
    paint = rng.integers(0, n_pal, (layers, width))
    key = ((np.arange(1, layers + 1)[:, None] * n_pal) + paint).astype(np.uint8)  # as the renderer codes them
    base = np.where(np.arange(height) >= 20, 1, 0).astype(np.uint8)
    shown = R._paint_keys(lo, hi, key, base)  # (width, height)
    for u in range(width):
        column = base.copy()
        for j in range(layers):  # far first: a nearer layer paints over
            column[lo[j, u]:hi[j, u]] = key[j, u]
        assert np.array_equal(shown[u], column), u
