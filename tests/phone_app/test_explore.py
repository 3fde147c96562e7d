"""Frontier exploration: the paper's rule, the coordinated policy, reachability, blacklist, bumps, fallbacks."""

from __future__ import annotations

import numpy as np

from phone_app.explore import Explorer, OtherRobot, Policy, frontier_mask

CELL = 250


def _pose_of(ex: Explorer, r: int, c: int, theta: int = 0) -> tuple[int, int, int]:
    x, y = ex.cell_center(r, c)
    return x, y, theta


def _open_map(rows=16, cols=16, seen_cols=8):
    grid = np.zeros((rows, cols), np.uint8)
    seen = np.zeros((rows, cols), bool)
    seen[:, :seen_cols] = True
    return grid, seen


def test_frontier_mask_seen_free_next_to_unseen_landmarks_excluded():
    grid, seen = _open_map(4, 4, 2)
    grid[0, 1] = 128
    f = frontier_mask(grid, seen)
    assert f[1, 1] and f[2, 1] and f[3, 1]
    assert not f[0, 1]  # a landmark is an obstacle, never a frontier
    assert not f[:, 0].any()


def test_nearest_reachable_frontier_cell_is_targeted_not_a_centroid():
    grid, seen = _open_map()
    ex = Explorer(16, 16, CELL)
    plan = ex.update(0, grid, seen, _pose_of(ex, 8, 3))
    assert plan.target == (8, 7)
    assert plan.reason == "frontier"
    assert plan.path.cells[0] == (8, 3) and plan.path.cells[-1] == (8, 7)
    assert plan.target_pose[2] == 0  # facing east, into the unknown
    # the same frontier walled off on the robot's side is unreachable -> the next reachable one wins
    grid[:, 5] = 128
    grid[0, 5] = 0
    ex2 = Explorer(16, 16, CELL)
    plan = ex2.update(0, grid, seen, _pose_of(ex2, 8, 3))
    assert plan.target is not None and plan.path is not None
    assert (0, 5) in plan.path.cells


def test_paper_rule_rejects_frontiers_near_the_other_robot():
    grid, seen = _open_map()
    ex = Explorer(16, 16, CELL, sensor_range_mm=1500)
    other = OtherRobot(pose=_pose_of(ex, 8, 7), target=None)
    plan = ex.update(0, grid, seen, _pose_of(ex, 8, 3), [other])
    assert plan.target is not None
    ox, oy = ex.cell_center(8, 7)
    tx, ty = ex.cell_center(*plan.target)
    assert (tx - ox) ** 2 + (ty - oy) ** 2 > 1500**2
    assert plan.target[1] == 7  # still a frontier cell of the column next to the unknown
    # every frontier within range of the other robot: the rule is relaxed rather than leaving the robot idle
    grid2, seen2 = _open_map(4, 4, 2)
    ex2 = Explorer(4, 4, CELL, sensor_range_mm=5000)
    plan = ex2.update(0, grid2, seen2, _pose_of(ex2, 0, 0), [OtherRobot(_pose_of(ex2, 3, 3))])
    assert plan.reason == "frontier (rule relaxed)" and ex2.counters.rule_relaxed == 1


def test_coordinated_policy_avoids_other_robots_target():
    grid, seen = _open_map()
    ex_paper = Explorer(16, 16, CELL, policy="paper")
    ex_coord = Explorer(16, 16, CELL, policy=Policy.COORDINATED)
    far_pose = _pose_of(ex_paper, 0, 0)  # the other robot stands far away, but its target is our nearest frontier
    other = OtherRobot(pose=far_pose, target=_pose_of(ex_paper, 8, 7))
    p1 = ex_paper.update(0, grid, seen, _pose_of(ex_paper, 8, 3), [other])
    p2 = ex_coord.update(0, grid, seen, _pose_of(ex_coord, 8, 3), [other])
    assert p1.target == (8, 7)
    ox, oy = ex_coord.cell_center(8, 7)
    tx, ty = ex_coord.cell_center(*p2.target)
    assert (tx - ox) ** 2 + (ty - oy) ** 2 > 1000**2


def test_progress_timeout_blacklists_and_success_clears_blacklist():
    grid, seen = _open_map()
    ex = Explorer(16, 16, CELL, progress_timeout_us=10_000_000)
    pose = _pose_of(ex, 8, 3)
    first = ex.update(0, grid, seen, pose).target
    assert first == (8, 7)
    ex.update(5_000_000, grid, seen, pose)  # stuck, not yet timed out
    assert ex.target == first
    plan = ex.update(11_000_000, grid, seen, pose)  # no progress for > 10 s
    assert first in ex.blacklist and plan.target != first and plan.replanned
    assert ex.counters.progress_timeouts == 1
    second = plan.target
    plan = ex.update(12_000_000, grid, seen, _pose_of(ex, *second))  # arrive: stay to face the unknown
    assert plan.target == second and len(plan.path) == 1 and plan.target_pose[2] == 0
    assert ex.blacklist == {first}
    ex.update(13_000_000, grid, seen, _pose_of(ex, *second))  # looked: success (still unknown: exhausted)
    assert ex.blacklist == set() and ex.counters.targets_reached == 1 and ex.exhausted[second]


def test_progress_resets_timeout():
    grid, seen = _open_map()
    ex = Explorer(16, 16, CELL, progress_timeout_us=10_000_000)
    ex.update(0, grid, seen, _pose_of(ex, 8, 1))
    ex.update(8_000_000, grid, seen, _pose_of(ex, 8, 3))  # moved closer
    ex.update(16_000_000, grid, seen, _pose_of(ex, 8, 3))  # 8 s since progress
    assert ex.blacklist == set() and ex.target == (8, 7)


def test_bump_marks_cell_ahead_and_triggers_replan():
    grid, seen = _open_map()
    ex = Explorer(16, 16, CELL, obstacle_ttl_us=30_000_000)
    pose = _pose_of(ex, 8, 3, theta=0)  # facing east
    p = ex.update(0, grid, seen, pose)
    assert (8, 4) in p.path.cells
    cell = ex.report_bump(1_000_000, pose)
    assert cell == (8, 4)
    p = ex.update(1_000_000, grid, seen, pose)
    assert p.replanned and (8, 4) not in p.path.cells
    assert ex.obstacles(1_000_000)[8, 4] and not ex.obstacles(31_000_001)[8, 4]  # evidence expires


def test_no_frontier_revisits_lowest_recency_landmark_else_looks_around():
    grid = np.zeros((8, 8), np.uint8)
    seen = np.ones((8, 8), bool)
    grid[1, 1] = 200
    grid[6, 6] = 3  # weakest landmark: go and check it
    ex = Explorer(8, 8, CELL)
    plan = ex.update(0, grid, seen, _pose_of(ex, 0, 4))
    assert plan.reason == "revisit"
    r, c = plan.target
    assert 2 <= max(abs(r - 6), abs(c - 6)) <= 4
    empty = Explorer(8, 8, CELL)
    plan = empty.update(0, np.zeros((8, 8), np.uint8), seen, _pose_of(empty, 0, 4))
    assert plan.target is None and plan.reason == "look_around"


def test_stood_on_cells_count_as_seen_free():
    grid = np.zeros((4, 4), np.uint8)
    seen = np.zeros((4, 4), bool)
    ex = Explorer(4, 4, CELL)
    ex.mark_visited(_pose_of(ex, 0, 0))
    ex.mark_visited(_pose_of(ex, 0, 1))
    plan = ex.update(0, grid, seen, _pose_of(ex, 0, 0))
    assert plan.target == (0, 1)


def test_gate_cell_is_a_frontier_when_unknown_lies_behind_it():
    grid, seen = _open_map(6, 5, 5)
    seen[:3, :] = False  # north part unknown
    grid[3, :] = 128  # wall line across...
    gates = np.zeros((6, 5), bool)
    gates[3, 2] = True  # ...with one gate
    seen[3, :] = True
    assert not frontier_mask(grid, seen).any()
    assert frontier_mask(grid, seen, gates=gates)[3, 2]
    ex = Explorer(6, 5, CELL)
    plan = ex.update(0, grid, seen, _pose_of(ex, 5, 2, 16384), gates=gates)
    assert plan.target == (3, 2) and plan.path.crawl[-1]


def test_bump_toward_the_border_marks_nothing_bump_while_backing_marks_behind():
    ex = Explorer(16, 16, CELL)
    x, y, _ = _pose_of(ex, 8, 15)
    assert ex.report_bump(0, (x, y, 0)) is None  # east of the last column is the border
    assert not ex.obstacles(0).any() and ex.counters.bumps == 1
    from phone_app.behaviour import MOTION_BEARING_BAU
    assert ex.report_bump(0, _pose_of(ex, 8, 3), MOTION_BEARING_BAU["back"]) == (8, 2)


def test_coordinated_policy_leaves_a_frontier_to_the_robot_closer_to_it():
    grid, seen = _open_map()
    ex = Explorer(16, 16, CELL, policy="coordinated")
    closer = OtherRobot(pose=_pose_of(ex, 8, 6), target=None)  # right next to our nearest frontier
    plan = ex.update(0, grid, seen, _pose_of(ex, 8, 3), [closer])
    assert plan.target is not None and abs(plan.target[0] - 8) >= 3


def test_walled_in_by_strong_landmarks_plans_through_them_rather_than_spinning():
    grid, seen = _open_map(8, 8, 8)
    seen[:, 5:] = False
    grid[2:7, 1] = grid[2:7, 5] = 200  # a closed box of "walls" seen many times (false, perhaps)
    grid[2, 1:6] = grid[6, 1:6] = 200
    ex = Explorer(8, 8, CELL)
    plan = ex.update(0, grid, seen, _pose_of(ex, 4, 3))
    assert plan.target is not None and plan.reason.endswith("(through weak walls)")
    assert ex.counters.walled_in == 1 and plan.path.cells[-1] == plan.target
    plan = ex.update(1, grid, seen, _pose_of(ex, 4, 3))  # keeps that target (and the relaxed terrain)
    assert plan.path is not None and not plan.replanned
    bumped = Explorer(8, 8, CELL)  # bump evidence is never planned through
    for cell in [(r, c) for r in range(2, 7) for c in range(1, 6) if r in (2, 6) or c in (1, 5)]:
        bumped.obstacle_until_us[cell] = 10**9
    stuck = bumped.update(0, grid, seen, _pose_of(bumped, 4, 3))
    assert stuck.reason in ("revisit", "look_around") and bumped.counters.walled_in == 0
