"""Each of the paper's recency rules (section 5.2), the team merge rule (5.3) and the seen mask."""

import pytest

from phone_app.fixedpoint import bau_from_deg
from phone_app.recency_map import GATE, WALL, RecencyMap, RecencyParams, segment_hits_circles
from phone_app.vision import Detection, VisionResult

# robot at the centre of cell (row 8, col 4) of a 16x16 map, facing east
POSE = (1125, 1875, 0)


def seen_wall(range_mm=875, bearing=0, cls="wall"):
    """Default: a contact on the west face (x = 2000) of cell (8, 8)."""
    return VisionResult(detections=[Detection(range_mm, bearing, cls, 200)])


def test_new_landmark_gets_128_in_the_cell_behind_the_contact():
    m = RecencyMap(16, 16, 250)
    m.observe(POSE, seen_wall(875 + 30))  # contact 30 mm past the west face of cell (8, 8)
    assert m.grid[8, 8] == 128 and m.kind[8, 8] == WALL
    assert int(m.occupied().sum()) == 1


def test_reseen_landmark_is_incremented_and_saturates_at_255():
    m = RecencyMap(16, 16, 250, RecencyParams(increment=50))
    for _ in range(2):
        m.observe(POSE, seen_wall())
    assert m.grid[8, 8] == 178
    for _ in range(5):
        m.observe(POSE, seen_wall())
    assert m.grid[8, 8] == 255


def test_paper_increment_of_one_and_default_of_four():
    m = RecencyMap(16, 16, 250, RecencyParams(increment=1))
    m.observe(POSE, seen_wall())
    m.observe(POSE, seen_wall())
    assert m.grid[8, 8] == 129
    m = RecencyMap(16, 16, 250)
    m.observe(POSE, seen_wall())
    m.observe(POSE, seen_wall())
    assert m.grid[8, 8] == 132


def test_contact_near_a_corner_goes_behind_the_face_nearest_along_the_ray():
    # contact at (1994, 2254): 6 mm before the line x = 2000, 4 mm past the line y = 2250; along the 30 deg ray
    # those are 6.9 mm and 8 mm of travel, so the west face of cell (6, 8) is the likelier one
    m = RecencyMap(16, 16, 250)
    m.observe((1128, 1755, 0), VisionResult(detections=[Detection(1000, bau_from_deg(30), "wall", 200)]))
    assert m.occupied().sum() == 1 and m.grid[6, 8] == 128


def test_far_detections_are_not_mapped():
    m = RecencyMap(16, 16, 250)
    m.observe(POSE, seen_wall(1625))
    assert not m.occupied().any()
    m = RecencyMap(16, 16, 250, RecencyParams(max_range_mm=None))
    m.observe(POSE, seen_wall(1625))
    assert m.grid[8, 11] == 128


def test_clear_before_hits_option_decrements_landmarks_in_front_of_a_detection():
    for clear, expected in ((False, 10), (True, 6)):
        m = RecencyMap(16, 16, 250, RecencyParams(clear_before_hits=clear))
        m.grid[8, 6] = 10
        m.observe(POSE, seen_wall())
        assert m.grid[8, 6] == expected


def test_gate_class_is_kept():
    m = RecencyMap(16, 16, 250)
    m.observe(POSE, seen_wall(cls="gate"))
    assert m.kind[8, 8] == GATE


def test_robots_are_not_mapped():
    m = RecencyMap(16, 16, 250)
    m.observe(POSE, VisionResult(detections=[Detection(1000, 0, "robot", 200, 5)]))
    assert not m.occupied().any()


def test_empty_ray_crossing_landmark_circle_decrements():
    m = RecencyMap(16, 16, 250)
    m.grid[8, 8] = 10
    m.grid[8, 14] = 10  # beyond the ray's length (2 m reaches x = 3125 mm; cell 14 centre is 3625)
    m.grid[5, 8] = 10  # 750 mm north of the ray: not crossed
    m.observe(POSE, VisionResult(free_rays=[(0, 2000)]))
    assert m.grid[8, 8] == 10 - 4
    assert m.grid[8, 14] == 10 and m.grid[5, 8] == 10


def test_decrement_saturates_at_zero_and_clears_the_landmark():
    m = RecencyMap(16, 16, 250, RecencyParams(decrement=7))
    m.grid[8, 6] = 5
    m.kind[8, 6] = WALL
    m.observe(POSE, VisionResult(free_rays=[(0, 2000)]))
    assert m.grid[8, 6] == 0 and m.kind[8, 6] == 0 and not m.occupied().any()


def test_crossings_per_frame_can_be_capped():
    fan = VisionResult(free_rays=[(bau_from_deg(d), 2000) for d in (-2, -1, 0, 1, 2)])  # all five cross (8, 8)
    per_ray = RecencyMap(16, 16, 250, RecencyParams(decrement=64))
    per_ray.grid[8, 8] = 255
    per_ray.observe(POSE, fan)
    assert per_ray.grid[8, 8] == 0  # the paper's per-ray reading: one frame erases even a saturated landmark
    capped = RecencyMap(16, 16, 250, RecencyParams(decrement=64, max_crossings_per_frame=1))
    capped.grid[8, 8] = 255
    capped.observe(POSE, fan)
    assert capped.grid[8, 8] == 255 - 64
    capped.observe(POSE, fan)
    assert capped.grid[8, 8] == 255 - 128  # each frame takes one decrement
    with pytest.raises(ValueError, match="bad parameters"):
        RecencyMap(16, 16, 250, RecencyParams(max_crossings_per_frame=-1))


def test_ray_grazing_outside_the_circle_does_not_decrement():
    m = RecencyMap(16, 16, 250, RecencyParams(circle_radius_mm=100))
    m.grid[7, 8] = 10  # centre (2125, 2125): 250 mm north of the ray through y = 1875
    m.observe(POSE, VisionResult(free_rays=[(0, 2000)]))
    assert m.grid[7, 8] == 10
    m.observe(POSE, VisionResult(free_rays=[(bau_from_deg(14), 2000)]))  # passes ~ 8 mm from the centre
    assert m.grid[7, 8] == 6


def test_seen_marks_swept_cells_only():
    m = RecencyMap(16, 16, 250)
    m.observe(POSE, VisionResult(free_rays=[(0, 1000)]))
    assert m.seen[8, 4:9].all()
    assert not m.seen[8, 10:].any() and not m.seen[7].any()


def test_merge_keeps_larger_recency_or_takes_received():
    m = RecencyMap(16, 16, 250)
    m.grid[1, 1] = 200
    m.merge_cell(1, 1, 150)
    assert m.grid[1, 1] == 200
    m.merge_cell(1, 1, 230)
    assert m.grid[1, 1] == 230
    m.merge_cell(2, 2, 40, GATE)
    assert m.grid[2, 2] == 40 and m.kind[2, 2] == GATE and m.seen[2, 2] == 1
    with pytest.raises(ValueError, match="outside"):
        m.merge_cell(16, 0, 10)
    with pytest.raises(ValueError, match="0..255"):
        m.merge_cell(0, 0, 300)


def test_segment_circle_integer_test_matches_geometry():
    hits = segment_hits_circles(0, 0, [1000], [0], [500, 500, 1101, -50, 1050], [99, 101, 0, 0, 0], 100)
    assert hits.tolist() == [[True, False, False, True, True]]


def test_detections_outside_grid_are_ignored():
    m = RecencyMap(16, 16, 250)
    m.observe((100, 100, bau_from_deg(180)), seen_wall(500))
    assert not m.occupied().any()
