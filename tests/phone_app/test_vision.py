"""Vision: ranges from the ground-contact row within a stated error, classes, free rays, certainty."""

import dataclasses
import math
import types

import numpy as np
import pytest

from phone_app.fixedpoint import bau_from_deg
from phone_app.vision import Vision, VisionResult, classify_motion
from world import render as R

VISION = Vision(R.DEFAULT_CAMERA)
PITCH = math.radians(20)


def wall_line(kind=R.WALL, col=8):
    g = np.zeros((16, 16), np.uint8)
    g[2:14, col] = kind
    return types.SimpleNamespace(grid=g, cell_m=0.25)


def centre_detection(res, cls):
    ds = [d for d in res.detections if d.cls == cls]
    return min(ds, key=lambda d: abs(d.bearing_bau))


@pytest.mark.parametrize("dist", [0.5, 0.75, 1.0, 1.25, 1.5, 1.75])
@pytest.mark.parametrize("kind,cls", [(R.WALL, "wall"), (R.GATE, "gate")])
def test_range_within_5_percent_without_sway(dist, kind, cls):
    frame = R.render(wall_line(kind), (2.0 - dist, 2.0, 0.32, 0.0, PITCH, 0.0), [], np.random.default_rng(1))
    d = centre_detection(VISION.process(frame), cls)
    expected = dist / math.cos(math.radians(d.bearing_bau * 360 / 65536))
    assert abs(d.range_mm / 1000 - expected) <= 0.05 * expected


@pytest.mark.parametrize("dist,tolerance", [(0.5, 0.10), (1.0, 0.15), (1.5, 0.25)])
def test_range_error_with_sway_is_bounded(dist, tolerance):
    """A 2 deg pitch error moves the contact row; range error ~ 2 deg / (sin d cos d) at depression d."""
    # gait sway: pitch +-2 deg, roll +-2 deg (what the body reports while stepping)
    for dp, roll in ((2, 2), (-2, -2), (2, -2)):
        pose = (2.0 - dist, 2.0, 0.32, 0.0, PITCH + math.radians(dp), math.radians(roll))
        d = centre_detection(VISION.process(R.render(wall_line(), pose, [], np.random.default_rng(2))), "wall")
        expected = dist / math.cos(math.radians(d.bearing_bau * 360 / 65536))
        assert abs(d.range_mm / 1000 - expected) <= tolerance * expected


def test_bearing_of_a_single_wall_cell():
    g = np.zeros((16, 16), np.uint8)
    g[7, 8] = R.WALL  # cell centre (2.125, 2.125), near face x = 2.0
    arena = types.SimpleNamespace(grid=g, cell_m=0.25)
    x, y = 1.0, 2.125
    yaw = math.radians(-10)  # wall 10 deg to the left
    res = VISION.process(R.render(arena, (x, y, 0.32, yaw, PITCH, 0.0), [], None))
    walls = [d for d in res.detections if d.cls == "wall"]
    assert walls
    assert min(abs(d.bearing_bau - bau_from_deg(10)) for d in walls) < bau_from_deg(4)


def test_wide_wall_gives_several_bearings():
    res = VISION.process(R.render(wall_line(), (1.0, 2.0, 0.32, 0.0, PITCH, 0.0), [], None))
    walls = [d for d in res.detections if d.cls == "wall"]
    assert len({d.bearing_bau for d in walls}) >= 10
    assert res.free_rays == []


def test_blur_and_stepping_lower_certainty():
    pose = (1.0, 2.0, 0.32, 0.0, PITCH, 0.0)
    sharp = centre_detection(VISION.process(R.render(wall_line(), pose, [], np.random.default_rng(3))), "wall")
    frame = R.render(wall_line(), pose, [], np.random.default_rng(3), blur=0.8)
    blurred = centre_detection(VISION.process(frame), "wall")
    stepping = centre_detection(VISION.process(frame, stepping=True), "wall")
    assert blurred.certainty < sharp.certainty * 2 // 3
    assert stepping.certainty < blurred.certainty


def test_robot_is_a_robot_not_a_landmark():
    g = np.zeros((16, 16), np.uint8)
    arena = types.SimpleNamespace(grid=g, cell_m=0.25)
    frame = R.render(arena, (1.0, 2.0, 0.32, 0.0, PITCH, 0.0), [(2.0, 2.0, R.ROBOT_COLOURS_BGR[1])], None)
    res = VISION.process(frame)
    assert [d.cls for d in res.detections] == ["robot"]
    d = res.detections[0]
    assert abs(d.range_mm - (1000 - int(R.ROBOT_RADIUS_M * 1000))) < 80
    assert abs(d.bearing_bau) < bau_from_deg(3)
    assert res.landmarks() == []
    # the free ray through the robot stops before it
    centre_ray = min(res.free_rays, key=lambda fr: abs(fr[0]))
    assert centre_ray[1] < d.range_mm


@pytest.mark.parametrize("bgr", [(0, 220, 255), (220, 60, 200), (80, 220, 80), (255, 160, 40), (60, 60, 255)])
def test_saturated_robot_colours_including_yellow_are_robots(bgr):
    g = np.zeros((16, 16), np.uint8)
    arena = types.SimpleNamespace(grid=g, cell_m=0.25)
    frame = R.render(arena, (1.0, 2.0, 0.32, 0.0, PITCH, 0.0), [(2.0, 2.0, bgr)], np.random.default_rng(7), blur=0.3)
    assert [d.cls for d in VISION.process(frame).detections] == ["robot"]


def test_empty_view_gives_free_rays_at_max_range():
    g = np.zeros((16, 16), np.uint8)
    arena = types.SimpleNamespace(grid=g, cell_m=0.25)
    res = VISION.process(R.render(arena, (0.5, 0.5, 0.32, math.radians(45), PITCH, 0.0), [], None))
    assert res.detections == []
    assert len(res.free_rays) == VISION.n_bands
    assert all(length == VISION.params.max_range_mm for _, length in res.free_rays)


def test_border_is_not_a_landmark_but_reported():
    g = np.zeros((16, 16), np.uint8)
    arena = types.SimpleNamespace(grid=g, cell_m=0.25)
    res = VISION.process(R.render(arena, (2.0, 1.0, 0.32, -math.pi / 2, PITCH, 0.0), [], None))
    assert res.landmarks() == []
    centre = min(res.border_rays, key=lambda b: abs(b[0]))
    assert abs(centre[1] - 1000) < 50
    for bearing, length in res.free_rays:
        assert length < 1000 / math.cos(math.radians(bearing * 360 / 65536)) * 0.95


def test_result_fields_are_ints_and_cycles_counted():
    res = VISION.process(R.render(wall_line(), (1.0, 2.0, 0.32, 0.0, PITCH, 0.0), [], np.random.default_rng(0)))
    assert isinstance(res, VisionResult) and res.cycles > 100_000
    for d in res.detections:
        assert all(type(v) is int for v in (d.range_mm, d.bearing_bau, d.certainty))
        assert 1 <= d.certainty <= 255
    for b, length in res.free_rays:
        assert type(b) is int and type(length) is int


def test_bad_frames_are_clear_errors():
    with pytest.raises(ValueError, match="uint8"):
        VISION.process(np.zeros((144, 176, 3), np.float32))
    with pytest.raises(ValueError, match="144, 176, 3"):
        VISION.process(np.zeros((100, 176, 3), np.uint8))
    with pytest.raises(ValueError, match="numpy"):
        VISION.process([[1, 2, 3]])


def test_accelerometer_motion_classes():
    standing = np.tile([0, 0, 56], (40, 1))
    rng = np.random.default_rng(0)
    stepping = standing + np.stack([np.zeros(40), np.zeros(40), rng.integers(-8, 9, 40)], axis=1).astype(int)
    lying = np.tile([56, 0, 2], (40, 1))
    assert classify_motion(standing) == "standing"
    assert classify_motion(stepping) == "stepping"
    assert classify_motion(lying) == "fallen"
    with pytest.raises(ValueError):
        classify_motion([[1, 2]])


def test_wall_whose_foot_hides_behind_a_gate_gives_no_false_short_range():
    g = np.zeros((16, 16), np.uint8)
    g[2:14, 8] = R.GATE  # lintel face 0.5 m ahead
    g[2:14, 10] = R.WALL  # 1.0 m: its foot is behind the lintel, its upper part shows above it
    arena = types.SimpleNamespace(grid=g, cell_m=0.25)
    res = VISION.process(R.render(arena, (1.5, 2.0, 0.32, 0.0, PITCH, 0.0), [], np.random.default_rng(4)))
    assert [d for d in res.detections if d.cls == "gate"]
    assert [d for d in res.detections if d.cls == "wall"] == []


@pytest.mark.parametrize("dist", [0.15, 0.25])
def test_wall_running_out_of_the_picture_gives_no_point_and_no_free_ray(dist):
    """A wall nearer than the nearest floor the camera sees (0.36 m) fills the image's bottom row: the row's
    range is only an upper bound (it would map the wall a cell too deep), so no detection, and no free ray
    through it either (a free ray would erase the wall)."""
    frame = R.render(wall_line(), (2.0 - dist, 2.0, 0.32, 0.0, PITCH, 0.0), [], np.random.default_rng(3))
    res = VISION.process(frame)
    assert not [d for d in res.landmarks() if abs(d.bearing_bau) < bau_from_deg(15)]
    assert not [ray for ray in res.free_rays if abs(ray[0]) < bau_from_deg(15)]
    keep = Vision(R.DEFAULT_CAMERA, dataclasses.replace(VISION.params, bottom_contacts=True)).process(frame)
    bounded = centre_detection(keep, "wall")
    assert bounded.range_mm >= 350 > dist * 1000  # what the switch keeps: the bound, not the wall's range


def test_lowest_rows_and_blob_statistics_are_the_masks_own():
    import cv2

    rng = np.random.default_rng(9)
    for _ in range(20):
        mask = np.where(rng.random((144, 176)) < 0.02, 255, 0).astype(np.uint8)
        mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))
        want = np.array([int(np.nonzero(mask[:, u])[0].max()) if mask[:, u].any() else -1 for u in range(176)])
        assert np.array_equal(VISION._bottoms(mask), want)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= 20
        keep[0] = False
        area = np.bincount(labels.ravel(), minlength=n)
        got = VISION._blob_stats(labels, area, keep)
        assert got.dtype == np.int32 and np.array_equal(got, stats[keep])
