"""The world container: bodies in one arena, seeded in order, seeing each other when they step."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from motions import default_motion_path
from world.arena import Arena, load_arena
from world.body import BODY_RADIUS_M, NO_NOISE, NoiseProfile
from world.gait import reference_trajectory
from world.world import CONTACT_TOLERANCE_M, World

TICK = 8000


def walk(kind: str, count: int) -> list[list[int]]:
    motion = json.loads(default_motion_path().read_text(encoding="utf-8"))
    pages = {p["number"]: p for p in motion["pages"]}
    stand = [512] * 19
    for sid, pos in pages[motion["commands"]["stand"]]["steps"][-1]["positions"].items():
        stand[int(sid)] = pos
    return [stand] * 10 + list(reference_trajectory(motion, motion["commands"][kind], count, start=stand))


def empty_arena() -> Arena:
    return Arena("empty", 0.25, 0.0, np.zeros((16, 16), dtype=np.uint8), (8, 2))


def test_bodies_start_at_the_arena_start_pose_unless_told() -> None:
    arena = load_arena("arena1")
    world = World(arena, seed=5)
    a = world.add_body("rogue")
    b = world.add_body("storm", (1.0, 1.0, 0.5))
    assert a.pose == pytest.approx(arena.start_pose())
    assert world.poses() == {"rogue": a.pose, "storm": (1.0, 1.0, 0.5)}
    with pytest.raises(ValueError, match="storm"):
        world.add_body("storm")
    with pytest.raises(ValueError, match="outside the arena"):
        world.add_body("lost", (-1.0, 2.0, 0.0))
    assert b.step_bias != a.step_bias


def test_same_seed_same_world_run() -> None:
    def run(seed: int) -> dict:
        world = World(empty_arena(), seed=seed)
        world.add_body("a", (1.0, 2.0, 0.0))
        world.add_body("b", (3.0, 2.0, math.pi))
        joints = walk("forward", 6)
        t = 0
        for j in joints:
            t += TICK
            world.update(t, {"a": j, "b": j})
        return world.poses()

    assert run(3) == run(3)
    assert run(3) != run(4)


def test_robots_walking_at_each_other_stop_in_contact() -> None:
    world = World(empty_arena(), seed=1, noise=NoiseProfile(collisions_to_fall=99, stumble_prob=0.0))
    world.add_body("a", (1.5, 2.0, 0.0))
    world.add_body("b", (2.5, 2.0, math.pi))
    t = 0
    blocked = {"a": 0, "b": 0}
    peak_torque = 0.0
    for j in walk("forward", 20):
        t += TICK
        for name, events in world.update(t, {"a": j, "b": j}).items():
            blocked[name] += sum(e.collided for e in events)
        peak_torque = max(peak_torque, max(abs(v) for v in world.bodies["a"].joint_torques().values()))
    a, b = world.bodies["a"], world.bodies["b"]
    gap = math.hypot(a.x - b.x, a.y - b.y)
    assert 2 * BODY_RADIUS_M - 1e-9 <= gap < 2 * BODY_RADIUS_M + CONTACT_TOLERANCE_M
    assert blocked["a"] > 0 and blocked["b"] > 0
    assert world.contacts() == [("a", "b")]
    assert peak_torque > 1.5
    assert max(abs(v) for v in a.joint_torques().values()) == 0.0  # standing still at the end: no push


def test_contacts_lists_overlapping_pairs_and_only_named_bodies_move() -> None:
    world = World(empty_arena(), seed=1, noise=NO_NOISE)
    world.add_body("a", (1.0, 1.0, 0.0))
    world.add_body("b", (1.1, 1.0, 0.0))  # entered on top of each other
    world.add_body("c", (3.0, 3.0, 0.0))
    assert world.contacts() == [("a", "b")]
    t = 0
    for j in walk("forward", 4):
        t += TICK
        world.update(t, {"c": j})
    assert world.poses()["a"] == (1.0, 1.0, 0.0) and world.poses()["b"] == (1.1, 1.0, 0.0)
    assert world.poses()["c"][0] == pytest.approx(3.2)
    with pytest.raises(ValueError, match="nobody"):
        world.update(t, {"nobody": walk("forward", 1)[0]})
