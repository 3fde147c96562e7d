"""Behaviour: pose + path -> (kind, count)."""

from __future__ import annotations

import pytest

from phone_app.behaviour import KINDS, Behaviour, BehaviourConfig, Command, fall_side_from_accel
from phone_app.fixedpoint import atan2_bau, bau_of_degrees
from phone_app.fixedpoint import wrap_bau_signed as wrap_bau
from phone_app.planner import Path

CELL = 250
NO_LOOK = BehaviourConfig(look_every_us=10**12)


def _path(*cells, crawl=None):
    return Path(tuple(cells), 0, tuple(crawl or [False] * len(cells)))


def _pose(b: Behaviour, r, c, deg=0):
    x, y = b.cell_center(r, c)
    return x, y, bau_of_degrees(deg)


def test_atan2_and_wrap():
    assert atan2_bau(0, 1) == 0 and atan2_bau(1, 0) == 16384 and atan2_bau(0, -1) == 32768
    assert atan2_bau(-1, 0) == 49152 and atan2_bau(1, 1) == 8192
    assert abs(atan2_bau(4, 3) - 9672) <= 2  # 53.13 degrees
    assert wrap_bau(65000) == -536 and wrap_bau(-40000) == 25536


def test_turn_toward_waypoint_then_walk_forward():
    b = Behaviour(16, 16, CELL, NO_LOOK)
    path = _path((8, 3), (7, 3), (6, 3))  # north
    cmd = b.next_command(0, _pose(b, 8, 3, 0), path)
    assert cmd == Command("turn_left", 6, "face_waypoint")  # 90 degrees = 6 x 15
    cmd = b.next_command(0, _pose(b, 8, 3, 75), path)
    assert cmd.kind == "turn_left" and cmd.count == 1  # 10 degrees < error <= 22.5 degrees: one step
    cmd = b.next_command(0, _pose(b, 8, 3, 95), path)
    assert cmd.kind == "forward" and cmd.count == 4  # 250 mm at 50 mm/step, capped at 4
    cmd = b.next_command(0, _pose(b, 8, 3, -90), _path((8, 3), (7, 3)))
    assert cmd.kind == "back"  # a one-cell jog right behind: step back instead of turning 180
    cmd = b.next_command(0, _pose(b, 8, 3, -90), path)
    assert cmd.kind.startswith("turn_")  # the path goes on north: worth turning around


def test_turn_right_and_sidestep():
    b = Behaviour(16, 16, CELL, NO_LOOK)
    far = _path((8, 3), (9, 3), (10, 3), (11, 3))  # south, but we only look at the next waypoint
    cmd = b.next_command(0, _pose(b, 8, 3, 45), far)
    assert cmd == Command("turn_right", 6, "face_waypoint")  # the path goes on south: turn (135 deg, capped)
    b2 = Behaviour(16, 16, CELL, NO_LOOK)
    cmd = b2.next_command(0, _pose(b2, 8, 3, 0), _path((8, 3), (9, 3)))
    assert cmd.kind == "side_right" and cmd.count == 8  # 250 mm at 30 mm per side step
    x, y, _ = _pose(b2, 8, 3)
    cmd = b2.next_command(0, (x - 600, y, 0), _path((8, 0), (8, 1), (8, 2), (8, 3)))
    assert cmd.kind in ("turn_left", "turn_right", "forward")


def test_crawl_through_gate_cell():
    b = Behaviour(16, 16, CELL, NO_LOOK)
    path = _path((8, 3), (8, 4), (8, 5), crawl=[False, True, False])
    cmd = b.next_command(0, _pose(b, 8, 3, 12), path)
    assert cmd.kind == "turn_right"  # line up tighter than for walking (7.5 degrees)
    cmd = b.next_command(0, _pose(b, 8, 3, 0), path)
    assert cmd.kind == "crawl" and cmd.count == (250 + 125 + 10) // 20  # through the gate cell and out
    # still in the gate cell: keep crawling out of it
    cmd = b.next_command(0, _pose(b, 8, 4, 0), path)
    assert cmd.kind == "crawl"


def test_fallen_gets_up_and_bump_backs_off():
    b = Behaviour(16, 16, CELL, NO_LOOK)
    path = _path((8, 3), (8, 4))
    assert b.next_command(0, _pose(b, 8, 3), path, fallen=True).kind == "getup_front"
    assert b.next_command(0, _pose(b, 8, 3), path, fallen=True, fall_side="back").kind == "getup_back"
    cmd = b.next_command(0, _pose(b, 8, 3), path, bumped=True)
    assert cmd == Command("back", 2, "bump")
    assert fall_side_from_accel(0, 0, 1000) == (False, "back")
    assert fall_side_from_accel(-1000, 0, 50) == (True, "front")
    assert fall_side_from_accel(1000, 0, 50) == (True, "back")


def test_periodic_look_around_then_resume():
    cfg = BehaviourConfig(look_every_us=10_000_000, look_chunks=8, look_chunk_steps=3)
    b = Behaviour(16, 16, CELL, cfg)
    path = _path((8, 3), (8, 4))
    assert b.next_command(0, _pose(b, 8, 3), path).kind == "forward"
    cmds = [b.next_command(10_000_000 + i, _pose(b, 8, 3), path) for i in range(8)]
    assert all(c == Command("turn_left", 3, "look_around") for c in cmds)  # 8 x 45 degrees = a full turn
    assert b.next_command(10_000_010, _pose(b, 8, 3), path).kind == "forward"


def test_no_path_rotates_in_place_and_at_goal_faces_target():
    b = Behaviour(16, 16, CELL, NO_LOOK)
    assert b.next_command(0, _pose(b, 8, 3), None).kind == "turn_left"
    b = Behaviour(16, 16, CELL, NO_LOOK)
    cmd = b.next_command(0, _pose(b, 8, 3, 0), _path((8, 3)), target_pose=(0, 0, bau_of_degrees(-90)))
    assert cmd == Command("turn_right", 6, "face_target")


def test_command_validation():
    assert set(KINDS) == {"forward", "back", "turn_left", "turn_right", "side_left", "side_right", "crawl",
                          "stand", "getup_front", "getup_back"}
    with pytest.raises(ValueError, match="unknown motion kind"):
        Command("moonwalk", 1)
    with pytest.raises(ValueError, match="count"):
        Command("forward", 300)


def test_back_off_moves_away_from_what_was_hit():
    b = Behaviour(16, 16, CELL, NO_LOOK)
    pose = _pose(b, 8, 3, 90)
    assert b.next_command(0, pose, _path((8, 3), (9, 3))).kind == "back"  # one-cell jog behind
    assert b.next_command(0, pose, _path((8, 3), (9, 3)), bumped=True).kind == "forward"
    b.next_command(0, _pose(b, 8, 3, 0), _path((8, 3), (7, 3)))  # side_left
    assert b.last_kind == "side_left"
    assert b.next_command(0, pose, None, bumped=True).kind == "side_right"


def test_fall_side_is_the_abs_rule_on_every_reading() -> None:
    """`fall_side_from_accel` (abs() written out) against the rule as stated, |az| * 2 < |ax| + |ay| or az < 0,
    over int8 readings on every axis (in steps of 5, both ends and zero included) and a few large units."""
    values = sorted(set(range(-128, 128, 5)) | {-128, -1, 0, 1, 127}) + [-40_000, 40_000]
    for ax in values:
        for ay in values:
            for az in values:
                want = abs(az) * 2 < abs(ax) + abs(ay) or az < 0
                assert fall_side_from_accel(ax, ay, az) == (want, "front" if ax < 0 else "back")
