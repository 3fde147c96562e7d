"""The body driven the real way: PlaybackEngine goal positions -> AX-12A servo physics -> present positions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.dynamixel import ERR_OVERLOAD
from firmware_emu import control_table as ct
from firmware_emu.bus import ServoBus
from firmware_emu.motion.loader import load_motion_file
from firmware_emu.motion.playback import PlaybackEngine
from firmware_emu.servo import AX12
from motions import default_motion_path
from world.arena import WALL, Arena
from world.body import BODY_RADIUS_M, NO_NOISE, Body, NoiseProfile

TICK = 8000


class Robot:
    """Engine + servos + body, bolted together the way the run assembly does it."""

    def __init__(self, body: Body) -> None:
        self.motion, warnings = load_motion_file(default_motion_path())
        assert warnings == []
        stand = self.motion.pages[self.motion.commands["stand"]].steps[-1].positions
        self.bus = ServoBus([AX12(i, position=stand[i]) for i in range(1, 19)])
        for servo in self.bus.servos:
            servo.write(ct.TORQUE_ENABLE, b"\x01")
        self.engine = PlaybackEngine(self.motion)
        self.engine.sync_positions(self.bus.positions())
        self.body = body
        self.t = 0
        self.events: list = []
        self.max_load = {sid: 0 for sid in range(1, 19)}

    def play(self, kind: str, count: int, until=None) -> list:
        """Play a command; `until(robot)` returning True halts it there (what a load guard does)."""
        self.engine.play(self.motion.commands[kind], count)
        got = []
        while self.engine.busy:
            if until is not None and until(self):
                self.engine.halt()
                break
            goals = self.engine.tick()
            slopes = self.engine.pop_slopes()
            if slopes:
                for sid, slope in slopes.items():
                    self.bus.servo(sid).write(ct.CW_SLOPE, bytes([slope, slope]))
            for sid, goal in (goals or {}).items():
                self.bus.servo(sid).goal_position = goal
            for sid, tau in self.body.joint_torques().items():
                self.bus.servo(sid).external_torque_nm = tau
            self.bus.advance(TICK)
            self.t += TICK
            got.extend(self.body.update(self.t, self.bus.positions(), []))
            for sid in range(1, 19):
                self.max_load[sid] = max(self.max_load[sid], self.bus.servo(sid).present_load & 0x3FF)
        done = [e for e in self.engine.pop_events() if e.kind == "done"]
        assert len(done) == 1 and (done[0].steps == count or until is not None)
        self.events.extend(got)
        return got

    def idle(self, ticks: int) -> list:
        got = []
        for _ in range(ticks):
            for sid, tau in self.body.joint_torques().items():
                self.bus.servo(sid).external_torque_nm = tau
            self.bus.advance(TICK)
            self.t += TICK
            got.extend(self.body.update(self.t, self.bus.positions(), []))
        return got


def open_arena(cells: dict | None = None) -> Arena:
    grid = np.zeros((16, 16), dtype=np.uint8)
    for (r, c), code in (cells or {}).items():
        grid[r, c] = code
    return Arena("t", 0.25, 90.0, grid, (15, 0))


@pytest.mark.parametrize("kind", ["forward", "back", "turn_left", "turn_right", "side_left", "side_right", "crawl"])
def test_engine_and_servos_make_one_step_per_middle_page(kind: str) -> None:
    robot = Robot(Body("r", open_arena(), (2.0, 2.0, 0.0), np.random.default_rng(1), NO_NOISE))
    got = robot.play(kind, 3)
    assert [e.kind for e in got] == [kind] * 3  # what the body did is what MOTION_DONE reports


def test_playback_timing_of_a_walk_and_a_crawl() -> None:
    robot = Robot(Body("r", open_arena(), (2.0, 2.0, 0.0), np.random.default_rng(1), NO_NOISE))
    robot.play("forward", 4)
    walk_ticks = robot.t // TICK
    robot.t = 0
    robot.play("crawl", 4)
    crawl_ticks = robot.t // TICK
    assert walk_ticks == 40 + 4 * 50 + 40       # start 0.32 s, 0.40 s per step, end 0.32 s
    assert crawl_ticks == 130 + 4 * 200 + 190   # crawl steps 1.6 s each
    gaps = np.diff([e.t_us for e in robot.events if e.kind == "forward"])
    assert set(gaps.tolist()) == {50 * TICK}


def test_a_wall_loads_the_leg_servos_into_overload() -> None:
    a = open_arena({(8, c): WALL for c in range(16)})  # wall at y in [1.75, 2.0]
    body = Body("r", a, (2.0, 1.45, math.pi / 2), np.random.default_rng(2), NoiseProfile(collisions_to_fall=99))
    robot = Robot(body)
    robot.play("forward", 8)
    assert any(e.collided for e in robot.events)
    assert body.y <= 1.75 - BODY_RADIUS_M + 1e-9
    # Present Load saturates (1023 = full torque) on the pushed hip and ankle servos, and they flag overload
    assert min(robot.max_load[sid] for sid in (11, 12, 15, 16)) >= 1000
    errors = [robot.bus.servo(sid).errors for sid in (11, 12, 15, 16)]
    assert any(err & ERR_OVERLOAD for err in errors)
    assert max(robot.max_load[sid] for sid in (1, 2, 7)) < 1000


def _overloaded(r: Robot) -> bool:
    return any(r.bus.servo(sid).errors & ERR_OVERLOAD for sid in range(1, 19))


def _pushing_a_wall_until_overload() -> tuple[Body, Robot]:
    """A robot walking into a wall (it never falls) until a leg servo flags overload, the wall pushing back."""
    a = open_arena({(8, c): WALL for c in range(16)})
    body = Body("r", a, (2.0, 1.45, math.pi / 2), np.random.default_rng(2), NoiseProfile(collisions_to_fall=99))
    robot = Robot(body)
    robot.play("forward", 20, until=_overloaded)
    assert max(abs(v) for v in body.joint_torques().values()) > 1.5
    return body, robot


def test_limp_servos_stop_pushing_the_wall_instead_of_folding() -> None:
    """Guard policy torque-off: the moment the legs give way the wall no longer pushes them."""
    body, robot = _pushing_a_wall_until_overload()
    for servo in robot.bus.servos:
        servo.write(ct.TORQUE_ENABLE, b"\x00")
    before = robot.bus.positions()
    assert robot.idle(100) == []
    after = robot.bus.positions()
    assert max(abs(v) for v in body.joint_torques().values()) == 0.0
    assert body.counters.pushes_released_by_yield == 1
    assert max(abs(after[i] - before[i]) for i in range(1, 19)) < 150  # gave way a little, did not fold up


def test_a_halted_robot_stops_pushing_so_recover_does_not_alarm_again() -> None:
    """Guard halts the walk (servos stay powered), the phone sends RECOVER: the wall must not overload them again."""
    body, robot = _pushing_a_wall_until_overload()
    robot.idle(5)
    for servo in robot.bus.servos:  # RECOVER: Torque Limit written again clears the overload shutdown
        servo.write(ct.TORQUE_LIMIT, bytes((0xFF, 0x03)))
    robot.idle(150)
    assert max(abs(v) for v in body.joint_torques().values()) == 0.0
    assert body.counters.pushes_released_by_stop == 1
    assert not _overloaded(robot)
