"""The shared world of a multi-process mission: arena, bodies, camera, accelerometer, deployment and scoring.

The world owns what is physical and what is judged: each robot's body (moved by the joint positions its
`maslam robot` process publishes every 8 ms tick), collisions between bodies, the camera frames it renders on
request, the accelerometer, sequential deployment from the start cell, and the score. It never reaches into a
robot's memory: the maps, targets and pose estimates it scores are the ones the robots report over the world link
(`bridge/world_link.py`).

Scoring is `maslam run`'s own code (`sim.metrics`): each robot is an `Embodiment` (as in `maslam run`, with the
same random streams) and a `PhoneRecord` filled from its JOINTS and REPORT messages, so the two kinds of run give
metrics.json files with the same keys computed the same way.

Time is the wall clock (a `VirtualClock` paced by `world.clock.run_paced`); the mission clock starts when the first
robot joins. A robot that leaves (BYE) or dies (its Zenoh liveliness token ends) is switched off in the world —
its body disappears, its last reported map still counts — and the mission goes on.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from bridge import world_link as wl
from bridge.auth import Authenticator, MissionKey
from bridge.errors import LinkError
from firmware_emu.motion.project_format import load_project
from motions import default_motion_path
from sim.embodiment import Embodied, Embodiment
from sim.metrics import Judged, PhoneRecord, Scoreboard
from sim.mission import (
    ACCEL_PERIOD_US,
    SAMPLE_PERIOD_US,
    TICK_US,
    MissionConfig,
    calibrated_camera,
    coverage_title,
    mission_settings,
    start_cell_free,
)
from sim.phone_units import to_phone_pose
from sim.streams import robot_streams
from world.clock import US_PER_S, VirtualClock, run_paced
from world.render import CameraModel

log = logging.getLogger(__name__)

NEIGHBOURS_PERIOD_US = 100_000  # how often each robot hears the distances to the others (radio link quality)
# A robot's liveliness can end before its last samples (final REPORT, BYE) are handled: they travel separately.
PRESENCE_GRACE_NS = 50_000_000


class NoRobotError(LinkError):
    """No robot joined within the join timeout."""


class RemoteRobot(Embodied):
    """The world's side of one robot process: its body, its link, and what it reported."""

    def __init__(self, world: World, index: int, name: str) -> None:
        cfg = world.cfg
        self.world = world
        self.index = index
        self.name = name
        self.addr = wl.robot_bdaddr(index)
        # as `maslam run`: the same streams, so the same body, accelerometer and camera noise
        self.embodiment = Embodiment(index, name, cfg.arena, robot_streams(cfg.seed, index), cfg.step_tap)
        self.record = PhoneRecord.blank(cfg.arena.rows, cfg.arena.cols, to_phone_pose(cfg.arena.start_pose()))
        self.reports = 0
        self.joints: list[wl.Joints] = []  # arrived since the last world tick, in order
        self.last_joints_us = -1
        self.joints_out_of_order = 0
        self.last_seq: int | None = None
        self.messages_lost = 0
        self.frame_requests: list[int] = []
        self.final_report = False
        self.said_bye = False
        self.lost_at_ns: int | None = None  # wall time its liveliness token ended
        self._last_torques: wl.Torques | None = None
        self._seq = 0
        # Default congestion control (drop when the queue is full): the world never waits for a robot, so a frozen
        # robot process cannot stall the mission for the others.
        self._key = wl.down_key(world.realm, name)
        self._publisher = world.session.declare_publisher(self._key)

    def apply_report(self, rep: wl.Report) -> None:
        rec = self.record
        if rep.grid.shape != rec.grid.shape:
            raise wl.WireError(f"REPORT: grid {rep.grid.shape}, the arena is {rec.grid.shape}")
        rec.grid, rec.target = rep.grid, rep.target
        rec.stats = {name: int(value) for name, value in rep.stats.items()}
        rec.cycles = dict(rep.cycles)
        self.reports += 1

    def send(self, msg: wl.Message) -> None:
        self._seq += 1
        try:
            self._publisher.put(wl.seal(self.world.auth, self._key, wl.encode(msg, self._seq)))
        except zenoh.ZError as exc:  # pragma: no cover - session closing under us
            log.debug("send to %s: %s", self.name, exc)

    def count_sequence(self, seq: int) -> None:
        """The robot numbers its messages: a gap is a message Zenoh did not deliver (it should not happen: the robot
        publishes reliably and blocks rather than drop)."""
        if self.last_seq is not None and seq > self.last_seq + 1:
            self.messages_lost += seq - self.last_seq - 1
        self.last_seq = seq

    def move_body(self, others: list[tuple[float, float]]) -> None:
        """Every tick's joint positions, in order and at the robot's tick times, not just the latest: the body tells
        steps from the joints' trajectory, and a robot process that fell behind sends its missed ticks in a burst."""
        for msg in self.joints:
            if msg.t_us <= self.last_joints_us:
                self.joints_out_of_order += 1
                continue
            self.last_joints_us = msg.t_us
            self.embodiment.move(msg.t_us, msg.as_bus_positions(), others)
        self.joints.clear()

    def send_torques(self, now_us: int) -> None:
        """Only changes go out (most ticks nothing touches the robot); the robot holds the last values."""
        msg = wl.Torques.from_dict(now_us, self.body.joint_torques())
        if self._last_torques is None or msg.torques_nm != self._last_torques.torques_nm:
            self.send(msg)
            self._last_torques = msg

    def deploy(self, now_us: int) -> None:
        self.embodiment.deploy(now_us)
        self.send(wl.Deployed(now_us))
        log.info("%s deployed at %.2f s", self.name, now_us / US_PER_S)

    def switch_off(self, why: str) -> None:
        if not self.gone:
            self.embodiment.gone = True
            log.log(logging.INFO if self.world.ended else logging.WARNING, "%s left the mission (%s)", self.name, why)

    def close(self) -> None:
        try:
            self._publisher.undeclare()
        except zenoh.ZError:  # pragma: no cover
            pass


# -- the world ---------------------------------------------------------------------------------------------------


@dataclass
class WorldOptions:
    realm: str = "maslam"
    frame_encoding: wl.FrameEncoding = wl.FrameEncoding.RAW
    join_timeout_s: float = 60.0  # how long to wait for the first robot
    final_wait_s: float = 3.0  # how long to wait for final reports after END
    key: MissionKey | None = None  # the mission key (bridge.auth); None = `--insecure`


class World:
    """The world side of a multi-process mission: scored by `sim.metrics` from what the robots report."""

    def __init__(self, cfg: MissionConfig, session: zenoh.Session, options: WorldOptions | None = None,
                 stop: threading.Event | None = None) -> None:
        if not 1 <= cfg.agents <= 254:
            raise ValueError(f"agents must be 1..254, got {cfg.agents}")
        self.cfg = cfg
        self.options = options or WorldOptions()
        self.realm = wl.check_realm(self.options.realm)
        self.session = session
        self.stop = stop or threading.Event()
        self.clock = VirtualClock()
        self.camera = CameraModel()
        motion_set, _warnings = load_project(default_motion_path())
        self.phone_camera = calibrated_camera(motion_set, cfg.arena, self.camera)  # what the phones' vision assumes
        self.robots: list[RemoteRobot] = []
        self.by_name: dict[str, RemoteRobot] = {}
        self.score = Scoreboard(cfg.arena, cfg.video_path)
        self.frames_rendered = 0
        self.recorder = cfg.recorder  # a sim.record.WorldRecorder, or None
        if self.recorder is not None:
            self.recorder.attach(self)
        self.worst_lag_us = 0
        self.ended = False
        self.auth = None if options.key is None else Authenticator(options.key)
        self.inbox = wl.Inbox(self.auth)
        self._presence: deque[tuple[str, bool]] = deque()
        prefix = f"maslam/mission/{self.realm}"
        self._subscriber = session.declare_subscriber(f"{prefix}/up/*", self.inbox)
        self._live = session.liveliness().declare_subscriber(f"{prefix}/robot/*", self._on_liveliness, history=True)
        self._token = session.liveliness().declare_token(wl.world_token(self.realm))

    # -- inputs (Zenoh threads file, the loop handles)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            name = wl.name_from_key(str(sample.key_expr))
        except wl.WireError:
            return
        self._presence.append((name, sample.kind == zenoh.SampleKind.PUT))

    def _handle_inputs(self, now_us: int) -> None:
        # Messages before presence: a robot's last words (final REPORT, BYE) and the end of its liveliness token
        # often arrive in the same tick.
        for name, seq, msg in self.inbox.drain():
            robot = self.by_name.get(name)
            if robot is not None:
                robot.count_sequence(seq)
            try:
                self._handle(now_us, name, msg)
            except wl.WireError as exc:
                self.inbox.counters.undecodable += 1
                log.warning("from %s: %s", name, exc)
        while self._presence:
            name, present = self._presence.popleft()
            robot = self.by_name.get(name)
            if robot is not None and not present and robot.lost_at_ns is None:
                robot.lost_at_ns = time.monotonic_ns()
        for robot in self.robots:
            if robot.lost_at_ns is not None and not robot.gone and \
                    time.monotonic_ns() - robot.lost_at_ns >= PRESENCE_GRACE_NS:
                robot.switch_off("its process is gone")

    def _handle(self, now_us: int, name: str, msg: wl.Message) -> None:
        if isinstance(msg, wl.Hello):
            self._join(name, msg)
            return
        robot = self.by_name.get(name)
        if robot is None:
            return  # not (yet) one of ours
        if isinstance(msg, wl.Joints):
            if robot.active:
                robot.joints.append(msg)
                robot.record.estimate, robot.record.dead_reckoning = tuple(msg.estimate), tuple(msg.dead_reckoning)
        elif isinstance(msg, wl.FrameRequest):
            if robot.active:
                robot.frame_requests.append(msg.request_id)
        elif isinstance(msg, wl.Report):
            robot.apply_report(msg)
            robot.final_report = robot.final_report or msg.final
        elif isinstance(msg, wl.Bye):
            robot.said_bye = True
            robot.switch_off("said goodbye")
        else:
            log.warning("%s sent a %s, which only the world sends", name, msg.KIND.name)

    def _join(self, name: str, hello: wl.Hello) -> None:
        if hello.name != name:
            self._refuse(name, f"HELLO names {hello.name!r} on the key of {name!r}")
            return
        robot = self.by_name.get(name)
        if robot is not None and not robot.gone:
            robot.send(self._welcome(robot))  # a repeated HELLO: our WELCOME crossed it
            return
        if robot is not None:
            self._refuse(name, f"the name {name!r} was already used in this mission")
        elif self.ended:
            self._refuse(name, "the mission is over")
        elif len(self.robots) >= self.cfg.agents:
            self._refuse(name, f"the mission is full ({self.cfg.agents} robots)")
        else:
            robot = RemoteRobot(self, len(self.robots), name)
            self.robots.append(robot)
            self.by_name[name] = robot
            robot.send(self._welcome(robot))
            log.info("%s joined as robot %d", name, robot.index)

    def _welcome(self, robot: RemoteRobot) -> wl.Welcome:
        arena = self.cfg.arena
        return wl.Welcome(robot.index, self.cfg.seed, arena.rows, arena.cols, int(round(arena.cell_m * 1000)),
                          to_phone_pose(arena.start_pose()), self.cfg.agents, int(round(self.cfg.phone_mhz * 1000)),
                          self.cfg.particles, self.cfg.policy, self.cfg.resampler, self.phone_camera.mount_height_m,
                          self.phone_camera.pitch_down_deg,
                          None if self.cfg.features is None else tuple(sorted(self.cfg.features)))

    def _refuse(self, name: str, reason: str) -> None:
        log.warning("refused %s: %s", name, reason)
        key = wl.down_key(self.realm, name)
        self.session.put(key, wl.seal(self.auth, key, wl.encode(wl.Refused(reason))))

    # -- the schedule (the same periods as `Mission.run`)

    def _tick(self) -> None:
        now = self.clock.now_us
        self._handle_inputs(now)
        for robot in self.robots:
            if robot.body is None and not robot.gone:
                due = robot.index * self.cfg.deploy_interval_s * US_PER_S
                if now >= due and start_cell_free(self.cfg.arena, [r.embodiment for r in self.robots]):
                    robot.deploy(now)
        active = [r for r in self.robots if r.active]
        for robot in active:
            others = [o.embodiment.xy for o in active if o is not robot]
            robot.move_body(others)
            robot.send_torques(now)
        for robot in active:
            for request_id in robot.frame_requests:
                image = self._render(robot)
                robot.send(wl.Frame.from_image(request_id, now, image, self.options.frame_encoding))
                if self.recorder is not None:
                    self.recorder.frame(robot, now, image)
            robot.frame_requests.clear()
        if self.recorder is not None:
            self.recorder.tick(now)

    def _render(self, robot: RemoteRobot) -> np.ndarray:
        others = [o.embodiment for o in self.robots if o.active and o is not robot]
        self.frames_rendered += 1
        return robot.embodiment.frame(self.camera, others)

    def judged(self) -> list[Judged]:
        return [Judged(r.embodiment, r.record) for r in self.robots]

    def _sample(self) -> None:
        self.score.sample(self.clock.now_s, self.judged())
        if self.recorder is not None:
            self.recorder.sample(self.clock.now_us)

    def metrics(self) -> dict:
        return self.score.metrics(self.judged(), mission_settings(self.cfg), self.cfg.minutes)

    def link_counters(self) -> dict:
        """What the world link received and dropped (world_link.json beside metrics.json): forged REPORTs end up
        here."""
        out: dict = {name: int(v) for name, v in vars(self.inbox.counters).items()}
        out["authenticated"] = self.auth is not None
        if self.auth is not None:
            out["auth"] = self.auth.counters.as_dict()
        return out

    def write_outputs(self, out: Path, metrics: dict) -> None:
        self.score.write_outputs(out, metrics, self.judged(), coverage_title(self.cfg))

    def _accel_tick(self) -> None:
        now = self.clock.now_us
        for robot in self.robots:
            if robot.active:
                robot.send(wl.Accel(now, robot.embodiment.accel_sample()))

    def _neighbours_tick(self) -> None:
        active = [r for r in self.robots if r.active]
        for robot in active:
            x, y, _ = robot.body.pose
            robot.send(wl.Neighbours({o.addr: math.hypot(o.body.pose[0] - x, o.body.pose[1] - y)
                                      for o in active if o is not robot}))

    # -- the run

    def wait_for_first_robot(self) -> None:
        deadline = time.monotonic() + self.options.join_timeout_s
        while not self.robots:
            if self.stop.is_set():
                return
            if time.monotonic() > deadline:
                raise NoRobotError(f"no robot joined realm {self.realm!r} within {self.options.join_timeout_s:g} s")
            self._handle_inputs(0)
            self.stop.wait(0.01)

    def run(self) -> dict | None:
        """Wait for the first robot, run the mission in wall time, collect final reports; returns metrics
        (None if stopped before any robot joined: nothing to score)."""
        self.wait_for_first_robot()
        if not self.robots:
            return None
        end_us = int(self.cfg.minutes * 60 * US_PER_S)
        self.clock.every(TICK_US, self._tick)
        self.clock.every(ACCEL_PERIOD_US, self._accel_tick, start_us=ACCEL_PERIOD_US // 2)
        self.clock.every(NEIGHBOURS_PERIOD_US, self._neighbours_tick, start_us=NEIGHBOURS_PERIOD_US // 4)
        self.clock.every(SAMPLE_PERIOD_US, self._sample, start_us=SAMPLE_PERIOD_US)
        if not self.stop.is_set():
            self.worst_lag_us = run_paced(self.clock, end_us, self.stop)
        if self.clock.now_us < end_us:  # interrupted: score what was done
            self.cfg.minutes = self.clock.now_us / US_PER_S / 60
            log.warning("mission interrupted at %.1f s", self.clock.now_s)
        self._finish()
        if self.worst_lag_us > 50_000:
            log.warning("the world ran up to %.0f ms behind the wall clock", self.worst_lag_us / 1000)
        return self.metrics()

    def _finish(self) -> None:
        """END to every robot still here, then wait (bounded) for their final reports."""
        self.ended = True
        now = self.clock.now_us
        for robot in self.robots:
            if not robot.gone:
                robot.send(wl.End(now))
        for robot in self.robots:
            if robot.messages_lost or robot.joints_out_of_order:
                log.warning("%s: %d messages lost, %d joint samples out of order", robot.name, robot.messages_lost,
                            robot.joints_out_of_order)
        deadline = time.monotonic() + self.options.final_wait_s
        waiting: list[str] = []
        while time.monotonic() < deadline:
            self._handle_inputs(now)
            waiting = [r.name for r in self.robots if not r.gone and not r.final_report]
            if not waiting:
                return
            time.sleep(0.01)
        log.warning("no final report from %s", ", ".join(waiting))

    def close(self) -> None:
        self.score.close()
        for robot in self.robots:
            robot.close()
        for entity in (self._token, self._live, self._subscriber):
            try:
                entity.undeclare()
            except zenoh.ZError:  # pragma: no cover
                pass
