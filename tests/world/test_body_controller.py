"""Phone -> controller -> SYNC WRITE bytes -> servos -> body, and the body's push back -> load guard -> ALARM."""

from __future__ import annotations

import math
import struct

import numpy as np

from bridge import phonelink as pl
from bridge.phonelink import MotionResult, MsgType
from bridge.stream import memory_pair
from firmware_emu.bus import LocalBusPort, ServoBus
from firmware_emu.controller import Controller
from firmware_emu.motion.loader import load_motion_file
from motions import default_motion_path
from world.arena import WALL, Arena
from world.body import BODY_RADIUS_M, Body, NoiseProfile

TICK = 8000


class Assembly:
    """One robot bolted together: controller + 18 servos + body, with the phone end of the link in the test."""

    def __init__(self, body: Body) -> None:
        motion_set, _ = load_motion_file(default_motion_path())
        self.commands = motion_set.commands
        self.servos = ServoBus.humanoid()
        self.phone, host = memory_pair("phone", "controller")
        self.ctl = Controller(motion_set, LocalBusPort(self.servos), host)
        self.body = body
        self.parser = pl.MessageParser()
        self.now = 0
        self.events: list = []
        self.messages: list[pl.Message] = []

    def send(self, msg: pl.Message) -> None:
        self.phone.write(msg.encode())

    def run(self, ticks: int) -> None:
        for _ in range(ticks):
            self.now += TICK
            self.ctl.tick(self.now)
            for sid, tau in self.body.joint_torques().items():
                self.servos.servo(sid).external_torque_nm = tau
            self.servos.advance(TICK)
            self.events += self.body.update(self.now, self.servos.positions(), [])
            self.messages += self.parser.feed(self.phone.read())

    def of_type(self, kind: MsgType) -> list[pl.Message]:
        return [m for m in self.messages if m.type == kind]


def arena(cells: dict | None = None) -> Arena:
    grid = np.zeros((16, 16), dtype=np.uint8)
    for (r, c), code in (cells or {}).items():
        grid[r, c] = code
    return Arena("t", 0.25, 90.0, grid, (15, 0))


def test_play_forward_moves_the_body_by_as_many_steps_as_motion_done_reports() -> None:
    robot = Assembly(Body("r", arena(), (2.0, 1.0, math.pi / 2), np.random.default_rng(1), NoiseProfile()))
    robot.run(5)
    robot.send(pl.play(1, robot.commands["forward"], 6))
    robot.run(40 + 6 * 50 + 40 + 30)
    done = robot.of_type(MsgType.MOTION_DONE)
    assert len(done) == 1
    page, result, steps = struct.unpack("<HBH", done[0].payload)
    assert (page, MotionResult(result), steps) == (robot.commands["forward"], MotionResult.COMPLETED, 6)
    assert [e.kind for e in robot.events] == ["forward"] * 6
    assert robot.body.y > 1.15


def test_walking_into_a_wall_raises_the_alarm_and_stops_the_motion() -> None:
    a = arena({(8, c): WALL for c in range(16)})  # wall at y in [1.75, 2.0]
    body = Body("r", a, (2.0, 1.45, math.pi / 2), np.random.default_rng(2), NoiseProfile(collisions_to_fall=99))
    robot = Assembly(body)
    robot.run(5)
    robot.send(pl.play(1, robot.commands["forward"], 30))
    robot.run(40 + 30 * 50 + 40)
    alarms = robot.of_type(MsgType.ALARM)
    assert alarms, "the load guard never saw the wall"
    servo_id = alarms[0].payload[0]
    assert servo_id in (11, 12, 13, 14, 15, 16)  # a pushed leg servo
    done = robot.of_type(MsgType.MOTION_DONE)
    assert len(done) == 1 and MotionResult(struct.unpack("<HBH", done[0].payload)[1]) == MotionResult.HALTED
    steps = [e for e in robot.events if e.kind == "forward"]
    assert any(e.collided for e in steps) and len(steps) < 30
    assert body.y <= 1.75 - BODY_RADIUS_M + 1e-9 and not body.fallen
