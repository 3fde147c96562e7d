"""The body: steps read off joint trajectories, paper-like noise, collisions, falls, camera and accelerometer."""

from __future__ import annotations

import json
import math
from functools import lru_cache

import numpy as np
import pytest

from motions import default_motion_path
from world.arena import GATE, WALL, Arena
from world.body import BODY_RADIUS_M, NO_NOISE, PAPER_NOISE, Body, NoiseProfile
from world.gait import reference_trajectory

TICK = 8000


@lru_cache(maxsize=1)
def motion() -> dict:
    return json.loads(default_motion_path().read_text(encoding="utf-8"))


@lru_cache(maxsize=1)
def stand() -> tuple[int, ...]:
    pages = {p["number"]: p for p in motion()["pages"]}
    out = [512] * 19
    for sid, pos in pages[motion()["commands"]["stand"]]["steps"][-1]["positions"].items():
        out[int(sid)] = pos
    return tuple(out)


@lru_cache(maxsize=32)
def trajectory(kind: str, count: int) -> tuple[tuple[int, ...], ...]:
    """Standing still for a moment, then the command's pages played for `count` middle pages."""
    page = motion()["commands"][kind]
    played = reference_trajectory(motion(), page, count, start=stand())
    return (stand(),) * 10 + tuple(tuple(j) for j in played)


def arena(rows: int = 16, cols: int = 16, cells: dict | None = None) -> Arena:
    grid = np.zeros((rows, cols), dtype=np.uint8)
    for (r, c), code in (cells or {}).items():
        grid[r, c] = code
    return Arena("test", 0.25, 90.0, grid, (rows - 1, 0))


class Runner:
    """Feeds trajectories to a body with a running clock and collects its events."""

    def __init__(self, body: Body) -> None:
        self.body = body
        self.t = 0
        self.events: list = []

    def play(self, kind: str, count: int = 1, others: list | None = None) -> list:
        got = []
        for joints in trajectory(kind, count):
            self.t += TICK
            got.extend(self.body.update(self.t, joints, others or []))
        self.events.extend(got)
        return got

    def hold(self, joints: tuple[int, ...], ticks: int) -> list:
        got = []
        for _ in range(ticks):
            self.t += TICK
            got.extend(self.body.update(self.t, joints, []))
        return got


def big_body(seed: int = 1, noise: NoiseProfile = PAPER_NOISE, pose=None) -> Body:
    a = arena(120, 120)
    return Body("r", a, pose or (15.0, 15.0, 0.0), np.random.default_rng(seed), noise)


def kinds(events: list) -> list[str]:
    return [e.kind for e in events]


# -- step counts and statistics --------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["forward", "back", "turn_left", "turn_right", "side_left", "side_right", "crawl"])
def test_each_command_takes_exactly_its_count_of_steps(kind: str) -> None:
    run = Runner(big_body(noise=NO_NOISE))
    assert kinds(run.play(kind, 3)) == [kind] * 3


def test_forward_steps_follow_the_paper_profile() -> None:
    body = big_body(seed=7)
    run = Runner(body)
    events = run.play("forward", 300)
    assert len(events) == 300 and not any(e.collided for e in events)
    lengths = np.array([math.hypot(e.dx, e.dy) for e in events])
    mean_expected = 0.05 * (1.0 + body.step_bias)
    assert abs(lengths.mean() - mean_expected) < 0.003
    assert 0.0125 < lengths.std() < 0.0175  # sigma 30 % of 5 cm
    drift = np.degrees([e.dtheta for e in events])
    assert abs(drift.mean()) < 0.6 and 2.5 < drift.std() < 3.5
    # each step moves along the heading it had (plus half its drift)
    heading = 0.0
    for e in events[:50]:
        direction = math.atan2(e.dy, e.dx)
        assert abs(math.remainder(direction - (heading + e.dtheta / 2), 2 * math.pi)) < 1e-9
        heading += e.dtheta


def test_step_bias_is_per_robot_and_within_ten_percent() -> None:
    biases = [big_body(seed=s).step_bias for s in range(200)]
    assert max(biases) <= 0.10 and min(biases) >= -0.10
    assert max(biases) > 0.08 and min(biases) < -0.08  # drawn across the whole range
    # the bias is systematic: a robot's long-run mean step differs from another's by the bias ratio
    a, b = big_body(seed=3), big_body(seed=4)
    means = []
    for body in (a, b):
        events = Runner(body).play("forward", 200)
        means.append(np.mean([math.hypot(e.dx, e.dy) for e in events]))
    assert abs(means[0] / means[1] - (1 + a.step_bias) / (1 + b.step_bias)) < 0.06


def test_turn_steps_rotate_in_place_by_fifteen_degrees() -> None:
    body = big_body(seed=2)
    run = Runner(body)
    left = run.play("turn_left", 60)
    right = run.play("turn_right", 60)
    assert kinds(left) == ["turn_left"] * 60 and kinds(right) == ["turn_right"] * 60
    dl, dr = np.degrees([e.dtheta for e in left]), np.degrees([e.dtheta for e in right])
    assert abs(dl.mean() - 15.0) < 1.5 and abs(dr.mean() + 15.0) < 1.5
    assert 3.0 < dl.std() < 5.0
    assert body.x == 15.0 and body.y == 15.0


@pytest.mark.parametrize(("kind", "sign"), [("side_left", 1.0), ("side_right", -1.0)])
def test_side_steps_move_sideways_three_centimetres(kind: str, sign: float) -> None:
    body = big_body(seed=5, pose=(15.0, 15.0, 0.0))  # facing east: left is north
    events = Runner(body).play(kind, 120)
    lengths = np.array([math.hypot(e.dx, e.dy) for e in events])
    assert abs(lengths.mean() - 0.03 * (1 + body.step_bias)) < 0.003 and 0.007 < lengths.std() < 0.013
    assert sign * (body.y - 15.0) > 3.0 and abs(body.x - 15.0) < 0.5 * abs(body.y - 15.0)


def test_back_steps_move_against_the_heading() -> None:
    body = big_body(seed=6, noise=NO_NOISE, pose=(15.0, 15.0, math.pi / 2))
    Runner(body).play("back", 10)
    assert body.y == pytest.approx(15.0 - 0.5) and body.x == pytest.approx(15.0)


def test_crawl_steps_are_two_centimetres_and_slow() -> None:
    body = big_body(seed=8)
    run = Runner(body)
    events = run.play("crawl", 60)
    assert kinds(events) == ["crawl"] * 60
    lengths = np.array([math.hypot(e.dx, e.dy) for e in events])
    assert abs(lengths.mean() - 0.02 * (1 + body.step_bias)) < 0.003 and 0.007 < lengths.std() < 0.013
    gaps = np.diff([e.t_us for e in events])
    assert gaps.min() >= 1_600_000 - 10 * TICK  # one crawl step per 1.6 s page, four times a walking step


def test_frozen_and_random_joints_move_nothing() -> None:
    rng = np.random.default_rng(0)
    body = big_body(seed=9)
    run = Runner(body)
    assert run.hold(stand(), 500) == []
    for _ in range(3000):
        run.t += TICK
        assert body.update(run.t, list(rng.integers(0, 1024, 19)), []) == []
    assert run.hold(tuple(int(v) for v in rng.integers(0, 1024, 19)), 500) == []
    assert body.pose == (15.0, 15.0, 0.0)


def test_bad_joint_input_is_a_clear_error() -> None:
    body = big_body()
    with pytest.raises(ValueError, match="servo id 1..18"):
        body.update(0, [512] * 10, [])
    with pytest.raises(TypeError, match="rng"):
        Body("r", arena(), (1.0, 1.0, 0.0), 1.5)


def test_same_seed_same_walk_and_other_seed_other_walk() -> None:
    def walk(seed: int) -> list:
        run = Runner(big_body(seed=seed))
        for kind in ("forward", "turn_left", "side_right", "back", "crawl"):
            run.play(kind, 4)
        return [(e.kind, e.t_us, e.dx, e.dy, e.dtheta) for e in run.events]

    assert walk(11) == walk(11)
    assert walk(11) != walk(12)


# -- collisions -------------------------------------------------------------------------------------------------

def test_walking_into_a_wall_stops_at_contact_and_pushes_on_the_legs() -> None:
    # a wall across row 8 (y in [1.75, 2.0]); the robot walks north from y = 1.0
    a = arena(cells={(8, c): WALL for c in range(16)})
    body = Body("r", a, (2.0, 1.0, math.pi / 2), np.random.default_rng(3),
                NoiseProfile(stumble_prob=0.0, collisions_to_fall=99))
    run = Runner(body)
    events = run.play("forward", 30)
    assert body.y <= 1.75 - BODY_RADIUS_M + 1e-9
    assert body.y > 1.75 - BODY_RADIUS_M - 0.01  # moved up to the contact, not short of it
    blocked = [e for e in events if e.collided]
    assert blocked and events.index(blocked[0]) > 5
    assert all(e.collided for e in events[events.index(blocked[0]) + 1:])
    # the torques are set at the blocked step, and last while the robot keeps pushing
    body2 = Body("r", a, (2.0, 1.0, math.pi / 2), np.random.default_rng(3),
                 NoiseProfile(stumble_prob=0.0, collisions_to_fall=99))
    run2 = Runner(body2)
    peak = {}
    for joints in trajectory("forward", 30):
        run2.t += TICK
        body2.update(run2.t, joints, [])
        for sid, tau in body2.joint_torques().items():
            peak[sid] = max(peak.get(sid, 0.0), abs(tau))
    for sid in (11, 12, 15, 16):
        assert peak[sid] > 1.5  # an AX-12A's stall torque: its load guard must see an overload
    assert peak[1] == peak[7] == 0.0  # arms and torso are not pushed
    # once it stops walking the push fades
    run2.hold(stand(), 100)
    assert max(abs(v) for v in body2.joint_torques().values()) == 0.0
    # and a step away from the wall ends the push at once: a blocked forward step, then straight into a back step
    joints, t_forward = None, None
    for joints in reference_trajectory(motion(), motion()["commands"]["forward"], 1, start=stand()):
        run2.t += TICK
        if body2.update(run2.t, joints, []):
            t_forward = run2.t
            break
    assert max(abs(v) for v in body2.joint_torques().values()) > 1.5
    back_middle = motion()["commands"]["back"] + 1  # B_M_L starts from the stance F_M_L ends in
    for step_joints in reference_trajectory(motion(), back_middle, 1, start=joints):
        run2.t += TICK
        events = body2.update(run2.t, step_joints, [])
        if events:
            break
    assert events[0].kind == "back" and not events[0].collided
    assert run2.t - t_forward < PAPER_NOISE.contact_hold_us  # the push would still be on without the free step
    assert max(abs(v) for v in body2.joint_torques().values()) == 0.0


def test_side_step_into_a_wall_pushes_on_the_hip_rolls() -> None:
    a = arena(cells={(r, 4): WALL for r in range(16)})  # wall at x in [1.0, 1.25]
    body = Body("r", a, (0.7, 2.0, math.pi / 2), np.random.default_rng(3), NoiseProfile(collisions_to_fall=99))
    run = Runner(body)
    peak = {}
    for joints in trajectory("side_right", 20):  # facing north, right is east
        run.t += TICK
        events = body.update(run.t, joints, [])
        assert all(e.kind == "side_right" for e in events)
        for sid, tau in body.joint_torques().items():
            peak[sid] = max(peak.get(sid, 0.0), abs(tau))
    assert body.x <= 1.0 - BODY_RADIUS_M + 1e-9
    assert peak[9] > 1.5 and peak[10] > 1.5 and peak[11] == 0.0


def test_the_border_is_a_wall() -> None:
    body = Body("r", arena(), (0.3, 2.0, math.pi), np.random.default_rng(1), NoiseProfile(collisions_to_fall=99))
    events = Runner(body).play("forward", 20)
    assert body.x == pytest.approx(BODY_RADIUS_M, abs=0.005) and body.x >= BODY_RADIUS_M
    assert events[-1].collided


def test_a_gate_blocks_walking_but_not_crawling() -> None:
    a = arena(cells={(8, c): GATE for c in range(16)})  # gate row: y in [1.75, 2.0]
    walker = Body("w", a, (2.0, 1.3, math.pi / 2), np.random.default_rng(1), NoiseProfile(collisions_to_fall=99))
    Runner(walker).play("forward", 20)
    assert walker.y <= 1.75 - BODY_RADIUS_M + 1e-9
    crawler = Body("c", a, (2.0, 1.3, math.pi / 2), np.random.default_rng(1), NoiseProfile(collisions_to_fall=99))
    events = Runner(crawler).play("crawl", 60)
    assert crawler.y > 2.0 + BODY_RADIUS_M  # through and out the other side
    assert not any(e.collided for e in events)


def test_another_robot_blocks_the_way_but_overlap_can_be_left() -> None:
    body = big_body(seed=4, noise=NoiseProfile(collisions_to_fall=99), pose=(15.0, 15.0, 0.0))
    run = Runner(body)
    other = [(15.6, 15.0)]
    events = run.play("forward", 30, others=other)
    assert math.hypot(body.x - 15.6, body.y - 15.0) >= 2 * BODY_RADIUS_M - 1e-9
    assert body.x > 15.6 - 2 * BODY_RADIUS_M - 0.01
    assert events[-1].collided
    # two robots entering at the same start pose overlap; walking away from each other is allowed
    body2 = big_body(seed=4, pose=(15.0, 15.0, 0.0))
    events = Runner(body2).play("forward", 5, others=[(14.98, 15.0)])
    assert not any(e.collided for e in events) and body2.x > 15.1


# -- falls --------------------------------------------------------------------------------------------------------

def test_repeated_collisions_knock_the_robot_over_and_only_the_right_getup_recovers() -> None:
    a = arena(cells={(8, c): WALL for c in range(16)})
    body = Body("r", a, (2.0, 1.5, math.pi / 2), np.random.default_rng(3), NoiseProfile(stumble_prob=0.0))
    run = Runner(body)
    events = run.play("forward", 20)
    falls = [e for e in events if e.kind == "fall"]
    assert len(falls) == 1 and body.fallen and body.face_down
    blocked_before = [e for e in events if e.collided and e.t_us <= falls[0].t_us]
    assert len(blocked_before) == PAPER_NOISE.collisions_to_fall
    assert all(e.kind == "fall" for e in events if e.t_us > falls[0].t_us) or events[-1] is falls[0]
    # lying down: walking moves nothing, the wrong getup does not help, the right one does
    pose = body.pose
    assert run.play("back", 4) == [] and body.pose == pose
    assert run.play("getup_back") == [] and body.fallen
    got = run.play("getup_front")
    assert kinds(got) == ["getup"] and not body.fallen
    assert kinds(run.play("back", 3)) == ["back"] * 3


def test_a_rare_stumble_falls_either_way() -> None:
    sure = NoiseProfile(stumble_prob=1.0)
    sides = set()
    for seed in range(12):
        body = big_body(seed=seed, noise=sure)
        events = Runner(body).play("forward", 3)
        assert kinds(events) == ["forward", "fall"] and body.fallen
        sides.add(body.face_down)
    assert sides == {True, False}
    never = big_body(seed=1, noise=NoiseProfile(stumble_prob=0.0))
    assert "fall" not in kinds(Runner(never).play("forward", 100))


def test_stumbles_happen_at_the_profile_rate() -> None:
    noise = NoiseProfile(stumble_prob=0.1)
    steps_to_fall = []
    for seed in range(40):
        body = big_body(seed=seed, noise=noise)
        run = Runner(body)
        taken = 0
        while not body.fallen and taken < 200:
            taken += sum(e.kind == "forward" for e in run.play("forward", 5))
        steps_to_fall.append(taken)
    assert 6 < np.mean(steps_to_fall) < 18  # geometric with p = 0.1 (mean 10), counted in pages of 5


def test_getup_from_the_back() -> None:
    body = big_body(seed=1)
    run = Runner(body)
    body.knock_over(run.t, face_down=False)
    assert run.play("getup_front") == [] and body.fallen
    assert kinds(run.play("getup_back")) == ["getup"] and not body.fallen


# -- camera and accelerometer ----------------------------------------------------------------------------------

def test_camera_sways_with_the_gait_and_rests_level() -> None:
    body = big_body(seed=1)
    run = Runner(body)
    run.hold(stand(), 10)
    x, y, z, yaw, pitch, roll = body.camera_pose()
    assert (x, y, yaw) == (15.0, 15.0, 0.0) and z == pytest.approx(0.32) and pitch == roll == 0.0
    assert body.camera_rate() == 0.0 and not body.stepping
    rolls, pitches, heights, rates, stepping = [], [], [], [], []
    for joints in trajectory("forward", 4):
        run.t += TICK
        body.update(run.t, joints, [])
        rates.append(body.camera_rate())
        stepping.append(body.stepping)
        cam = body.camera_pose()
        heights.append(cam[2])
        pitches.append(cam[4])
        rolls.append(cam[5])
    assert max(rolls) > math.radians(6) and min(rolls) < -math.radians(6)  # leaning onto each foot
    assert max(pitches) > math.radians(2)
    assert max(rates) > 1.0  # the lean turns the head at over a radian per second
    assert 0.5 < sum(stepping) / (4 * 50) < 0.95  # most of each middle page is spent on one foot
    assert 0.28 < min(heights) < 0.32  # walk-ready crouch is lower
    yaws = []
    for joints in trajectory("turn_left", 2):
        run.t += TICK
        body.update(run.t, joints, [])
        yaws.append(body.camera_pose()[3] - body.theta)
    assert max(yaws) == pytest.approx(math.radians(10), abs=0.01)  # half the pelvis yaw of the open stance
    crawl = Runner(big_body(seed=1))
    crawl.play("crawl", 1)
    for joints in trajectory("crawl", 3)[200:400]:
        crawl.t += TICK
        crawl.body.update(crawl.t, joints, [])
    assert crawl.body.camera_pose()[2] < 0.2


def test_accelerometer_reads_gravity_at_rest_gait_while_walking_and_the_fall() -> None:
    body = big_body(seed=1)
    run = Runner(body)
    run.hold(stand(), 10)
    assert body.accel_g() == pytest.approx((0.0, 0.0, 1.0))
    samples = []
    for joints in trajectory("forward", 4):
        run.t += TICK
        body.update(run.t, joints, [])
        samples.append(body.accel_g())
    s = np.array(samples)
    assert s[:, 1].std() > 0.05 and s[:, 2].std() > 0.01  # lateral sway and vertical bounce
    assert np.all(np.abs(s) < 2.0)
    body.knock_over(run.t, face_down=False)
    assert body.accel_g()[0] > 0.9  # lying on the back: gravity's reaction on +x
    body.knock_over(run.t, face_down=True)
    assert body.accel_g()[0] < -0.9
    x, y, z, _, pitch, _ = body.camera_pose()
    assert z < 0.1 and pitch > math.radians(70)


def test_pushed_says_exactly_when_the_torques_are_not_all_zero() -> None:
    """`Body.pushed` lets the mission hand the servos zeros without the mapping: it must be False exactly on the
    ticks whose `joint_torques()` is eighteen 0.0s (a walk into a wall, the push, its release)."""
    a = arena(cells={(8, c): WALL for c in range(16)})
    body = Body("r", a, (2.0, 1.0, math.pi / 2), np.random.default_rng(3),
                NoiseProfile(stumble_prob=0.0, collisions_to_fall=99))
    run = Runner(body)
    seen = set()
    for joints in trajectory("forward", 30) + (stand(),) * 100:
        run.t += TICK
        body.update(run.t, joints, [])
        torques = body.joint_torques()
        assert body.pushed == any(v != 0.0 for v in torques.values())
        if not body.pushed:
            assert torques == dict.fromkeys(range(1, 19), 0.0)
        seen.add(body.pushed)
    assert seen == {True, False}


def test_torsos_kept_with_the_history_are_the_torsos_worked_out_again() -> None:
    """The accelerometer, the camera pose and the camera rate read each history entry's torso kept with the entry
    (`_torso_at`); against the same body with every kept torso forgotten before each reading (each entry worked
    out again through `_torso`), the readings are identical, through walking, standing, repeats of a pose, falls
    both ways and getting up."""
    import random
    from collections import deque

    rng = random.Random(4)
    body = big_body(seed=2)
    run = Runner(body)
    walk = list(trajectory("forward", 3)) + list(trajectory("turn_left", 2))
    kept = 0
    for tick in range(1500):
        roll = rng.random()
        if roll < 0.6:
            joints = walk[tick % len(walk)]
        elif roll < 0.8:
            joints = stand()
        else:
            joints = tuple([0] + [512 + rng.randrange(-300, 300) for _ in range(18)])
        run.t += TICK
        body.update(run.t, joints, [])
        if tick % 300 == 150:
            body.knock_over(run.t, face_down=rng.random() < 0.5)
        elif tick % 300 == 220:
            body.fallen = False  # up again
        got = (body.accel_g(), body.camera_pose(), body.camera_rate())
        kept += sum(t is not None for t in body._uprights)
        saved = body._uprights
        body._uprights = deque([None] * len(saved), maxlen=saved.maxlen)
        again = (body.accel_g(), body.camera_pose(), body.camera_rate())
        body._uprights = saved
        assert got == again, tick
        for joints_kept, torso in zip(body._history, body._uprights, strict=True):
            assert torso is None or torso == Body._upright_torso(joints_kept)
    assert kept > 3000
