"""LiDAR robots share walls: the wire format (round trip, splitting, every malformed input named), the merge of
teammates' walls into a map, and a two-robot mission whose radios carry them (authenticated, as the humanoids')."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge import crc
from lidar_app import team
from lidar_app.ekf_slam import EkfSlam, Observation
from lidar_app.robot import LidarRobot, LidarRobotConfig
from sim.lidar_mission import LidarMission
from world.arena import load_arena


def test_wall_messages_round_trip_and_split_at_the_mtu():
    segs = [((0.001 * k, 1.0), (0.001 * k, 2.5)) for k in range(200)]
    sdus = team.encode(3, 41, segs)
    assert len(sdus) == math.ceil(200 / team.PER_MESSAGE) and all(len(s) <= team.MAX_SDU for s in sdus)
    back = [team.decode(s) for s in sdus]
    assert [m.part for m in back] == list(range(len(sdus))) and {m.parts for m in back} == {len(sdus)}
    assert all(m.sender == 3 and m.seq == 41 for m in back)
    got = [seg for m in back for seg in m.segments]
    assert np.allclose(np.array(got), np.array(segs), atol=5e-4)
    assert team.decode(team.encode(0, 0, [])[0]).segments == []


@pytest.mark.parametrize("mutate, what", [
    (lambda b: b[:5], "truncated"),
    (lambda b: b"X" + b[1:], "bad_magic"),
    (lambda b: b[:1] + b"\x09" + b[2:], "bad_version"),
    (lambda b: b[:-1] + bytes([b[-1] ^ 1]), "bad_crc"),
])
def test_malformed_wall_messages_are_refused_with_what_and_where(mutate, what):
    good = team.encode(1, 2, [((0.0, 0.0), (1.0, 0.0))])[0]
    with pytest.raises(team.WallMessageError) as exc:
        team.decode(mutate(good))
    assert exc.value.what == what and "byte" in str(exc.value)


def test_a_length_that_disagrees_with_the_count_is_refused_even_with_a_good_crc():
    good = bytearray(team.encode(1, 2, [((0.0, 0.0), (1.0, 0.0))])[0])
    good[7] = 2  # claims two segments
    body = bytes(good[:-2])
    with pytest.raises(team.WallMessageError, match="bad_length"):
        team.decode(body + crc.x25(body).to_bytes(2, "little"))


def test_oriented_segments_keep_the_obstacle_on_the_right():
    # the wall y = 2 seen from below: its EKF normal points up (alpha = pi/2), the obstacle is above the line
    seg = team.oriented(2.0, math.pi / 2, -1.0, 0.5)
    (x0, y0), (x1, y1) = seg
    assert (y0, y1) == pytest.approx((2.0, 2.0)) and x1 < x0  # walking west, north is on the right
    rho, alpha, s0, s1 = team.face_of(seg)
    assert (rho, alpha, s0, s1) == pytest.approx((2.0, math.pi / 2, -1.0, 0.5))
    cells = team.rasterise([seg], 16, 16, 0.25)
    above, below = 16 - 1 - 8, 16 - 1 - 7  # the cell row just north of y = 2 m and the one just south
    assert cells[above, 0:4].all() and not cells[above, 5:].any() and not cells[below].any()  # x in [0, 1] m


def test_merge_skips_own_walls_extends_a_teammates_and_adds_new_ones():
    ekf = EkfSlam((1.0, 1.0, 0.0))
    ekf.observe([Observation(1.0, math.pi / 2, (-0.5, 1.0), (0.5, 1.0))])  # own wall y = 2
    own = [ekf.wall(0)]
    walls = team.TeamWalls(0.12, math.radians(15))
    walls.merge(2, [team.oriented(2.0, math.pi / 2, 1.0, 2.0)], own)          # on the own wall: nothing new
    assert walls.own == 1 and walls.walls == []
    walls.merge(2, [team.oriented(3.0, 0.0, 0.0, 1.0)], own)                  # the wall x = 3: new
    walls.merge(3, [team.oriented(3.02, 0.0, 0.9, 2.0)], own)                 # more of it, from another robot
    walls.merge(3, [team.oriented(3.0, math.pi, -1.0, 0.0)], own)             # x = 3 seen from the east: new
    assert walls.added == 2 and walls.extended == 1 and len(walls.walls) == 2
    assert walls.walls[0].stretches == [pytest.approx([0.0, 2.0], abs=0.03)] and walls.walls[0].senders == {2, 3}


def test_a_robot_map_gains_its_teammates_walls_where_it_has_not_seen_free():
    arena = load_arena("arena1")
    robot = LidarRobot("L1", arena.rows, arena.cols, arena.cell_m, arena.start_pose(), LidarRobotConfig(),
                       np.random.default_rng(0))
    assert not robot.map().any()
    robot.receive(1, [team.oriented(3.0, 0.0, 1.0, 2.0)])  # the line x = 3 m, obstacle east of it
    m = robot.map()
    col = int(3.0 / arena.cell_m)
    rows = [arena.rows - 1 - int(y / arena.cell_m) for y in (1.1, 1.5, 1.9)]
    assert all(m[r, col] == 64 for r in rows) and m.sum() > 0 and not m[:, col - 1].any()


def test_two_lidar_robots_share_walls_over_the_authenticated_radio():
    arena = load_arena("arena2")
    shared = LidarMission(arena, agents=2, minutes=0.4, seed=1, deploy_interval_s=2.0).run()
    alone = LidarMission(arena, agents=2, minutes=0.4, seed=1, deploy_interval_s=2.0, share_walls=False).run()
    assert shared["share_walls"] and not alone["share_walls"]
    for r in shared["per_robot"]:
        assert r["wall_messages_sent"] > 5 and r["wall_messages_received"] > 5 and r["wall_messages_bad"] == 0, r
    assert sum(r["teammate_walls"] for r in shared["per_robot"]) > 0
    assert all(r["wall_messages_sent"] == 0 and r["teammate_walls"] == 0 for r in alone["per_robot"])
    # a teammate's walls cover what a robot's own scans have not reached yet
    assert sum(r["coverage"] for r in shared["per_robot"]) >= sum(r["coverage"] for r in alone["per_robot"])
    again = LidarMission(arena, agents=2, minutes=0.4, seed=1, deploy_interval_s=2.0).run()
    assert again == shared, "the same seed gives the same metrics, radio and random mission key included"
