"""Straight faces: the heading modulo a quarter turn from one frame, and its use in the particle filter."""

import math
import types

import numpy as np
import pytest

from phone_app.faces import FaceParams, find_faces, quarter_turn_residual
from phone_app.fixedpoint import bau_from_deg
from phone_app.localization import FilterParams, ParticleFilter
from phone_app.recency_map import RecencyMap
from phone_app.vision import Face, Vision, VisionResult
from world import render as R

VISION = Vision(R.DEFAULT_CAMERA)
PITCH = math.radians(20)
TAN_Q14 = VISION.col_tan_q14


def arena_with(cells):
    g = np.zeros((16, 16), np.uint8)
    for r, c in cells:
        g[r, c] = R.WALL
    return types.SimpleNamespace(grid=g, cell_m=0.25)


def residual_deg(heading_deg, face):
    return int(quarter_turn_residual(bau_from_deg(heading_deg) + face.angle_bau)) * 360 / 65536


@pytest.mark.parametrize("yaw_deg", [-20, -7, 0, 12, 25])
@pytest.mark.parametrize("dist", [0.6, 1.0, 1.4])
def test_a_wall_face_gives_the_heading_modulo_90_within_1_5_degrees(yaw_deg, dist):
    wall = arena_with([(r, 10) for r in range(2, 14)])  # a long wall, face at x = 2.5 m
    frame = R.render(wall, (2.5 - dist, 2.0, 0.32, math.radians(yaw_deg), PITCH, 0.0), [],
                     np.random.default_rng(3))
    faces = VISION.process(frame).faces
    assert faces, "no face found"
    best = max(faces, key=lambda f: f.points)
    assert abs(residual_deg(yaw_deg, best)) <= 1.5


def test_the_border_gives_a_face_too():
    empty = arena_with([])
    frame = R.render(empty, (2.0, 2.8, 0.32, math.radians(80), PITCH, 0.0), [], np.random.default_rng(4))
    res = VISION.process(frame)
    assert res.border_rays and res.faces
    assert all(abs(residual_deg(80, f)) <= 1.5 for f in res.faces)


def test_a_corner_is_split_into_two_faces_both_axis_aligned():
    block = arena_with([(r, c) for r in range(6, 10) for c in range(8, 12)])  # a 1 m block, corner (2.0, 1.5)
    frame = R.render(block, (1.2, 0.7, 0.32, math.radians(45), PITCH, 0.0), [], np.random.default_rng(5))
    faces = VISION.process(frame).faces
    assert len(faces) >= 2
    assert all(abs(residual_deg(45, f)) <= 2.0 for f in faces)
    angles = sorted(int(quarter_turn_residual(f.angle_bau - bau_from_deg(45))) for f in faces)
    assert angles[-1] - angles[0] < bau_from_deg(5)  # both faces agree on the heading


def test_fit_on_synthetic_points():
    """A line x cos(phi) + y sin(phi) = d in the robot frame, cut by every column's plane (x, x tan b)."""
    bearings = np.radians(np.linspace(26, -26, 176))
    tan = np.round(16384 * np.tan(bearings)).astype(np.int64)
    for normal_deg in (-30, 0, 17, 40):
        phi = math.radians(normal_deg)
        x = np.round(1000 / (math.cos(phi) + np.tan(bearings) * math.sin(phi))).astype(np.int64)
        x = np.where(x <= 1600, x, 0)
        faces = find_faces(x, tan)
        assert len(faces) == 1
        f = faces[0]
        expected = (normal_deg + 90) % 180  # the face runs at right angles to its normal
        assert abs(f.angle_bau * 360 / 65536 - expected) < 0.5
        assert f.points == int((x > 0).sum())


def test_short_ragged_or_far_contacts_give_no_face():
    tan = TAN_Q14
    assert find_faces(np.zeros(176, np.int64), tan) == []
    short = np.zeros(176, np.int64)
    short[80:88] = 900  # 8 columns
    assert find_faces(short, tan) == []
    far = np.full(176, 1900, np.int64)  # beyond max_range_mm
    assert find_faces(far, tan) == []
    ragged = np.where(np.arange(176) % 2 == 0, 800, 1200).astype(np.int64)  # jumps everywhere
    assert find_faces(ragged, tan, FaceParams()) == []


def test_faces_weigh_particles_by_heading_modulo_a_quarter_turn():
    m = RecencyMap(16, 16, 250)  # no map at all: the cue needs none
    pf = ParticleFilter(4, (2000, 2000, 0), seed=1, start_sd_mm=0, start_sd_bau=0,
                        params=FilterParams(resampler="systematic", use_face_offsets=False))
    pf.th[:] = [bau_from_deg(d) for d in (10, 14, 100, 30)]
    face = Face(angle_bau=bau_from_deg(80), sd_bau=bau_from_deg(2), points=40, length_mm=400, range_mm=900)
    pf.update(VisionResult(faces=[face]), m)  # world face at 90 deg for a heading of 10 (or 100) deg
    assert pf.w[0] == pf.w[2]  # a quarter turn apart: the cue cannot tell them
    assert pf.w[0] > 2 * pf.w[1] > 0  # 4 degrees off
    assert pf.w[1] > 2 * pf.w[3]  # 20 degrees off


def test_faces_can_be_switched_off():
    # both cues off (they are separate switches since issue 15: tests/phone_app/test_method.py)
    m = RecencyMap(16, 16, 250)
    pf = ParticleFilter(2, (2000, 2000, 0), seed=1, start_sd_mm=0, start_sd_bau=0,
                        params=FilterParams(resampler="systematic", use_faces=False, use_face_offsets=False))
    pf.th[:] = [bau_from_deg(10), bau_from_deg(30)]
    face = Face(angle_bau=bau_from_deg(80), sd_bau=bau_from_deg(2), points=40, length_mm=400, range_mm=900)
    pf.update(VisionResult(faces=[face]), m)
    assert pf.w[0] == pf.w[1]


@pytest.mark.parametrize("yaw_deg", [-15, 0, 10])
@pytest.mark.parametrize("dist", [0.45, 0.7, 0.95])
def test_a_wall_face_centroid_lies_on_its_grid_line_seen_from_the_true_pose(yaw_deg, dist):
    """The position cue: from the true pose, the fitted face's centroid is on the wall's grid line (x = 2.5 m)."""
    wall = arena_with([(r, 10) for r in range(2, 14)])
    x0, y0, yaw = 2.5 - dist, 2.0, math.radians(yaw_deg)
    frame = R.render(wall, (x0, y0, 0.32, yaw, PITCH, 0.0), [], np.random.default_rng(6))
    faces = VISION.process(frame).faces
    assert faces, "no face found"
    f = max(faces, key=lambda f: f.points)
    cx = x0 * 1000 + f.range_mm * math.cos(yaw) - f.lateral_mm * math.sin(yaw)
    assert abs(cx - 2500) <= 30 + 60 * dist  # within the cue's sigma at that range (50 mm + 6 %)


def test_face_offsets_weigh_particles_by_position_across_the_face_modulo_one_cell():
    m = RecencyMap(16, 16, 250)  # no map: a face is on some grid line, whichever
    pf = ParticleFilter(4, (2000, 2000, 0), seed=1, start_sd_mm=0, start_sd_bau=0,
                        params=FilterParams(resampler="systematic", use_faces=True))
    # heading 0 (east), face 500 mm ahead running north-south: its line is x = particle x + 500
    pf.x[:] = [2000, 2060, 2250, 2125]  # on a line / 60 mm off / one cell over (same) / half a cell off
    pf.y[:] = 2000
    pf.th[:] = 0
    face = Face(angle_bau=bau_from_deg(90), sd_bau=bau_from_deg(2), points=40, length_mm=400, range_mm=500,
                lateral_mm=0)
    pf.update(VisionResult(faces=[face]), m)
    assert pf.w[0] == pf.w[2]  # a cell apart: the cue cannot tell them
    assert pf.w[0] > pf.w[1] > pf.w[3] > 0


def test_face_offsets_use_the_axis_the_face_runs_along():
    m = RecencyMap(16, 16, 250)
    pf = ParticleFilter(2, (2000, 2000, 0), seed=1, start_sd_mm=0, start_sd_bau=0,
                        params=FilterParams(resampler="systematic"))
    # heading north, a face 500 mm ahead runs east-west: only y matters, so moving x changes nothing...
    pf.x[:] = [2000, 2100]
    pf.y[:] = [2000, 2000]
    pf.th[:] = bau_from_deg(90)
    face = Face(angle_bau=bau_from_deg(90), sd_bau=bau_from_deg(2), points=40, length_mm=400, range_mm=500)
    pf.update(VisionResult(faces=[face]), m)
    assert pf.w[0] == pf.w[1]
    # ...and moving y does
    pf2 = ParticleFilter(2, (2000, 2000, 0), seed=1, start_sd_mm=0, start_sd_bau=0,
                         params=FilterParams(resampler="systematic"))
    pf2.x[:] = 2000
    pf2.y[:] = [2000, 2100]
    pf2.th[:] = bau_from_deg(90)
    pf2.update(VisionResult(faces=[face]), m)
    assert pf2.w[0] > pf2.w[1]


def test_face_offsets_can_be_switched_off_and_skip_far_faces():
    m = RecencyMap(16, 16, 250)
    for params, face_range in ((FilterParams(resampler="systematic", use_face_offsets=False), 500),
                               (FilterParams(resampler="systematic"), 1500)):
        pf = ParticleFilter(2, (2000, 2000, 0), seed=1, start_sd_mm=0, start_sd_bau=0, params=params)
        pf.x[:] = [2000, 2125]
        pf.th[:] = 0
        face = Face(angle_bau=bau_from_deg(90), sd_bau=bau_from_deg(2), points=40, length_mm=400,
                    range_mm=face_range)
        pf.update(VisionResult(faces=[face]), m)
        assert pf.w[0] == pf.w[1]


def test_runs_are_the_maximal_stretches_of_usable_contacts_cut_at_range_jumps():
    from phone_app.faces import _runs

    p = FaceParams()
    rng = np.random.default_rng(3)
    for _ in range(200):
        fwd = np.where(rng.random(176) < 0.8, rng.integers(0, 2200, 176), 0) // 50 * 50
        fwd = np.maximum(fwd, 0).astype(np.int64)
        ok = (fwd > 0) & (fwd <= p.max_range_mm)
        runs = _runs(fwd, p)
        covered = np.zeros(176, bool)
        for a, b in runs:
            assert a < b and ok[a:b].all() and not covered[a:b].any()
            covered[a:b] = True
            for c in range(a + 1, b):  # no jump inside a run
                assert abs(int(fwd[c]) - int(fwd[c - 1])) <= p.jump_mm + (max(int(fwd[c]), int(fwd[c - 1])) >> 4)
            # maximal: the columns next to it are unusable or across a jump
            for c, d in ((a - 1, a), (b - 1, b)):
                if 0 <= c and d < 176 and ok[c] and ok[d]:
                    assert abs(int(fwd[d]) - int(fwd[c])) > p.jump_mm + (max(int(fwd[c]), int(fwd[d])) >> 4)
        assert np.array_equal(covered, ok)
        assert runs == sorted(runs)
