"""A run as Foxglove sees it: every robot's truth, beliefs, senses and wires on topics with Foxglove's well-known
schemas, written to `run.mcap` and/or served live over Foxglove's WebSocket server.

Why a recorder object and not prints in the mission: the mission calls `tick()` and `sample()` at its own points
(only when a recorder is configured) and everything else is read off the robots through what the assembly and the
embodiment already expose. Three things are only seen as they happen, so the recorder puts a pass-through tap in
front of them once a robot has them: the phone's vision (the frames it processed and what it found), its IrDA
link (controller events) and its team radio mesh (team messages). A tap calls what it wraps exactly once with the
same arguments and returns its result untouched, and nothing here draws from a random stream, so a recorded run
gives the same metrics.json as an unrecorded one (tests/sim/test_record.py).

Every message is stamped with simulated time (log time and the message's own timestamp). docs/foxglove.md lists the
topics, their schemas and rates.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import foxglove
import numpy as np
from foxglove import channels as fc
from foxglove import messages as fm

from bridge import phonelink
from bridge.l2cap.channel import SduReceived
from firmware_emu.control_table import DEG_PER_UNIT
from firmware_emu.motion.playback import DEFAULT_TICK_US
from phone_app import team as team_codec
from phone_app.fixedpoint import BAU_PER_TURN
from sim.mission import mission_settings
from sim.phone_units import from_phone_point, from_phone_pose

if TYPE_CHECKING:
    from sim.mission import Mission, Robot

log = logging.getLogger(__name__)

POSE_EVERY_TICKS = 10  # poses, particles, transforms and servos: every 10th 8 ms tick (80 ms, 12.5 Hz)
WORLD = "world"

SERVO_CENTRE = 512
JPEG_QUALITY = 85

COUNTERS_SCHEMA = {"title": "maslam.Counters", "type": "object", "properties": {
    "irda_phone": {"type": "object"}, "irda_chip": {"type": "object"}, "l2cap": {"type": "object"},
    "phone": {"type": "object"}, "team": {"type": "object"}}}
TEAM_SCHEMA = {"title": "maslam.TeamMessage", "type": "object", "properties": {
    "robot": {"type": "string"}, "direction": {"type": "string"}, "bytes": {"type": "integer"},
    "peers": {"type": "integer"}, "sender": {"type": "integer"}, "seq": {"type": "integer"},
    "cells": {"type": "integer"}, "snapshot": {"type": "boolean"}, "target": {"type": "boolean"},
    "acks": {"type": "integer"}, "pose_mm": {"type": "array", "items": {"type": "integer"}}}}


def stamp(t_us: int) -> fm.Timestamp:
    return fm.Timestamp(t_us // 1_000_000, (t_us % 1_000_000) * 1000)


def yaw_quaternion(theta: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def planar_pose(x: float, y: float, theta: float, z: float = 0.0) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=yaw_quaternion(theta))


def grid_message(t_us: int, grid: np.ndarray, cell_m: float) -> fm.Grid:
    """A uint8 grid with row 0 north as a foxglove.Grid in the world frame (its rows go north from the origin)."""
    data = np.ascontiguousarray(np.flipud(np.asarray(grid, np.uint8)))
    rows, cols = data.shape
    return fm.Grid(timestamp=stamp(t_us), frame_id=WORLD, pose=planar_pose(0.0, 0.0, 0.0), column_count=cols,
                   cell_size=fm.Vector2(x=cell_m, y=cell_m), row_stride=cols, cell_stride=1,
                   fields=[fm.PackedElementField(name="value", offset=0, type=fm.PackedElementFieldNumericType.Uint8)],
                   data=data.tobytes())


class RecorderError(OSError):
    """The recording cannot start: the MCAP file cannot be written or the live port cannot be bound."""


class _VisionTap:
    """In front of the phone's vision: each processed frame and its result go to the recorder."""

    def __init__(self, inner, on_result) -> None:
        self._inner, self._on_result = inner, on_result

    def process(self, frame: np.ndarray, *args, **kwargs):
        result = self._inner.process(frame, *args, **kwargs)
        self._on_result(frame, result)
        return result

    def __getattr__(self, name: str):
        return getattr(self._inner, name)


class _LinkTap:
    """In front of the phone's IrDA link: every controller message the phone reads goes to the recorder."""

    def __init__(self, inner, on_message) -> None:
        self._inner, self._on_message = inner, on_message

    def messages(self):
        msgs = self._inner.messages()
        for msg in msgs:
            self._on_message(msg)
        return msgs

    def __getattr__(self, name: str):
        return getattr(self._inner, name)


class _MeshTap:
    """In front of the phone's radio mesh: team messages sent and received go to the recorder."""

    def __init__(self, inner, on_team) -> None:
        self._inner, self._on_team = inner, on_team

    def broadcast(self, data: bytes) -> int:
        sent = self._inner.broadcast(data)
        self._on_team("sent", data, sent)
        return sent

    def poll(self):
        events = self._inner.poll()
        for ev in events:
            if isinstance(ev, SduReceived):
                self._on_team("received", ev.data, 1)
        return events

    def __getattr__(self, name: str):
        return getattr(self._inner, name)


class _RobotChannels:
    def __init__(self, name: str, ctx: foxglove.Context) -> None:
        self.true = fc.PoseInFrameChannel(f"/{name}/pose/true", context=ctx)
        self.estimate = fc.PoseInFrameChannel(f"/{name}/pose/estimate", context=ctx)
        self.dead_reckoning = fc.PoseInFrameChannel(f"/{name}/pose/dead_reckoning", context=ctx)
        self.particles = fc.PointCloudChannel(f"/{name}/particles", context=ctx)
        self.map = fc.GridChannel(f"/{name}/map", context=ctx)
        self.camera = fc.CompressedImageChannel(f"/{name}/camera", context=ctx)
        self.detections = fc.SceneUpdateChannel(f"/{name}/detections", context=ctx)
        self.servos = fc.JointStatesChannel(f"/{name}/servos", context=ctx)
        self.team = foxglove.Channel(f"/{name}/team", schema=TEAM_SCHEMA, context=ctx)
        self.counters = foxglove.Channel(f"/{name}/counters", schema=COUNTERS_SCHEMA, context=ctx)


class RunRecorder:
    """Records a mission on a Foxglove context; sinks: an MCAP file (`mcap_path`) and/or a live WebSocket server
    (`live_port`, paced to `live_speed` times real time). Give it to `MissionConfig.recorder`; call `close()` after
    the mission (the MCAP file appears under its name only then, complete)."""

    def __init__(self, mcap_path: Path | None = None, live_port: int | None = None, live_speed: float = 1.0,
                 live_host: str = "127.0.0.1") -> None:
        self.ctx = foxglove.Context()
        self.mcap_path = None if mcap_path is None else Path(mcap_path)
        self._tmp: Path | None = None
        self._writer = None
        self.server = None
        self.live_speed = live_speed
        self.counts: dict[str, int] = {}
        self.mission: Mission | None = None
        self._wall0: float | None = None
        self._sim0_us = 0
        self._tapped: set[tuple[str, str]] = set()
        self._pending_team: list[tuple[Robot, str, bytes, int]] = []
        if self.mcap_path is not None:
            self._tmp = self.mcap_path.with_name(f".{self.mcap_path.name}.partial")
            try:
                with contextlib.suppress(FileNotFoundError):
                    self._tmp.unlink()  # left by a run that was killed
                self._writer = foxglove.open_mcap(self._tmp, context=self.ctx, allow_overwrite=True)
            except OSError as exc:
                raise RecorderError(f"cannot write {self.mcap_path}: {exc}") from None
        if live_port is not None:
            try:
                self.server = foxglove.start_server(name="maslam", host=live_host, port=live_port, context=self.ctx,
                                                    capabilities=[foxglove.Capability.Time])
            except RuntimeError as exc:  # the SDK's FoxgloveError
                self.abandon()
                raise RecorderError(f"cannot start the Foxglove live server on {live_host}:{live_port}: {exc}") \
                    from None
            log.info("Foxglove live view on ws://%s:%d", live_host, self.server.port)
        self.arena_channel = fc.GridChannel("/arena", context=self.ctx)
        self.team_map = fc.GridChannel("/team/map", context=self.ctx)
        self.tf = fc.FrameTransformsChannel("/tf", context=self.ctx)
        self.events = fc.LogChannel("/events", context=self.ctx)
        self.team_log = fc.LogChannel("/team/log", context=self.ctx)
        self.robots: dict[str, _RobotChannels] = {}

    @property
    def port(self) -> int | None:
        return None if self.server is None else self.server.port

    # -- hooks the mission calls -----------------------------------------------------------------------------------

    def attach(self, mission: Mission) -> None:
        """Called once by the mission after its robots are built: channels per robot, the vision and link taps."""
        self.mission = mission
        self._sim0_us = mission.clock.now_us
        for robot in mission.robots:
            self._channels(robot.name)
            phone = robot.phone
            phone.vision = _VisionTap(phone.vision, lambda f, r, _rb=robot: self._on_frame(_rb, f, r))
            phone.link = _LinkTap(phone.link, lambda m, _rb=robot: self._on_controller(_rb, m))
        arena = mission.cfg.arena
        self._log(self.arena_channel, grid_message(mission.clock.now_us, arena.grid, arena.cell_m))
        self._write_settings(mission.cfg)

    def _write_settings(self, cfg) -> None:  # noqa: ANN001 - sim.mission.MissionConfig
        """What the run was (metrics.json's head) as the MCAP file's metadata, so the file explains itself."""
        if self._writer is not None:
            self._writer.write_metadata("maslam.run", {k: str(v) for k, v in mission_settings(cfg).items()}
                                        | {"minutes": str(cfg.minutes), "time": "simulated"})

    def _channels(self, name: str) -> _RobotChannels:
        if name not in self.robots:
            self.robots[name] = _RobotChannels(name, self.ctx)
        return self.robots[name]

    def tick(self, now_us: int) -> None:
        """End of every 8 ms tick: team messages of this tick; poses, particles, transforms and servos at the pose
        rate; in a live run, the pacing."""
        mission = self.mission
        for robot in mission.robots:
            if robot.phone.mesh is not None and (robot.name, "mesh") not in self._tapped:
                robot.phone.mesh = _MeshTap(robot.phone.mesh, lambda d, b, n, _rb=robot: self._pending_team.append(
                    (_rb, d, b, n)))
                self._tapped.add((robot.name, "mesh"))
        for robot, direction, data, peers in self._pending_team:
            self._on_team(now_us, robot, direction, data, peers)
        self._pending_team.clear()
        if (now_us // DEFAULT_TICK_US) % POSE_EVERY_TICKS:
            return
        transforms = []
        for robot in mission.robots:
            if robot.active:
                transforms += self._poses(now_us, robot)
        self._after_poses(now_us, transforms)

    def _after_poses(self, now_us: int, transforms: list) -> None:
        if transforms:
            self._log(self.tf, fm.FrameTransforms(transforms=transforms), now_us)
        if self.server is not None:
            self.server.broadcast_time(now_us * 1000)
            self._pace(now_us)

    def sample(self, now_us: int) -> None:
        """Once a simulated second (the scoreboard's instant): the maps, the arena again (so a live viewer joining
        late sees it) and the counters."""
        mission = self.mission
        arena = mission.cfg.arena
        self._log(self.arena_channel, grid_message(now_us, arena.grid, arena.cell_m), now_us)
        grids = []
        for robot in mission.robots:
            grid = self._grid_of(robot)
            grids.append(grid)
            self._log(self._channels(robot.name).map, grid_message(now_us, grid, arena.cell_m), now_us)
            self._log(self._channels(robot.name).counters, self._counters(robot), now_us)
        if grids:
            self._log(self.team_map, grid_message(now_us, np.maximum.reduce(grids), arena.cell_m), now_us)

    def close(self) -> None:
        """Finish the MCAP file (renamed into place only now) and stop the live server."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            os.replace(self._tmp, self.mcap_path)
        if self.server is not None:
            self.server.stop()
            self.server = None

    def abandon(self) -> None:
        """The run failed: stop everything and leave no file that looks like a complete recording."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            with contextlib.suppress(FileNotFoundError):
                self._tmp.unlink()
        self.close()

    # -- what is recorded ------------------------------------------------------------------------------------------

    def _log(self, channel, message, t_us: int | None = None) -> None:
        t_us = self.mission.clock.now_us if t_us is None else t_us
        channel.log(message, log_time=t_us * 1000)
        topic = channel.topic()
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _log_poses(self, now_us: int, name: str, true, est, dr) -> None:
        ch = self._channels(name)
        ts = stamp(now_us)
        for channel, pose in ((ch.true, true), (ch.estimate, est), (ch.dead_reckoning, dr)):
            self._log(channel, fm.PoseInFrame(timestamp=ts, frame_id=WORLD, pose=planar_pose(*pose)), now_us)

    def _transforms(self, now_us: int, name: str, body, est) -> list[fm.FrameTransform]:
        """world -> robot (truth), world -> robot/estimate, robot -> robot/camera."""
        ts = stamp(now_us)
        x, y, th = body.pose
        _cx, _cy, cz, cyaw, cpitch, _roll = body.camera_pose()
        cam_q = _camera_quaternion(cyaw - th, self.mission.phone_camera.pitch_rad + cpitch)
        return [
            fm.FrameTransform(timestamp=ts, parent_frame_id=WORLD, child_frame_id=name,
                              translation=fm.Vector3(x=x, y=y, z=0.0), rotation=yaw_quaternion(th)),
            fm.FrameTransform(timestamp=ts, parent_frame_id=WORLD, child_frame_id=f"{name}/estimate",
                              translation=fm.Vector3(x=est[0], y=est[1], z=0.0), rotation=yaw_quaternion(est[2])),
            fm.FrameTransform(timestamp=ts, parent_frame_id=name, child_frame_id=f"{name}/camera",
                              translation=fm.Vector3(x=0.0, y=0.0, z=cz), rotation=cam_q),
        ]

    def _poses(self, now_us: int, robot: Robot) -> list[fm.FrameTransform]:
        ch = self._channels(robot.name)
        ts = stamp(now_us)
        est = from_phone_pose(robot.phone.pf.estimate())
        dr = from_phone_pose(robot.phone.pf.dead_reckoning())
        self._log_poses(now_us, robot.name, robot.body.pose, est, dr)
        pf = robot.phone.pf
        pts = np.zeros((pf.n, 4), np.float32)
        pts[:, 0], pts[:, 1] = pf.x / 1000.0, pf.y / 1000.0
        pts[:, 3] = (pf.th % BAU_PER_TURN) * (2 * math.pi / BAU_PER_TURN)
        fields = [fm.PackedElementField(name=n, offset=4 * i, type=fm.PackedElementFieldNumericType.Float32)
                  for i, n in enumerate(("x", "y", "z", "heading"))]
        self._log(ch.particles, fm.PointCloud(timestamp=ts, frame_id=WORLD, pose=planar_pose(0.0, 0.0, 0.0),
                                              point_stride=16, fields=fields, data=pts.tobytes()), now_us)
        joints = [fm.JointState(name=f"servo{servo.id}",
                                position=math.radians((servo.present_position - SERVO_CENTRE) * DEG_PER_UNIT),
                                velocity=math.radians(servo.velocity * DEG_PER_UNIT), effort=servo.motor_torque_nm)
                  for servo in robot.hw.servos]
        self._log(ch.servos, fm.JointStates(timestamp=ts, joints=joints), now_us)
        return self._transforms(now_us, robot.name, robot.body, est)

    def _log_image(self, now_us: int, name: str, frame: np.ndarray) -> None:
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if ok:
            self._log(self._channels(name).camera, fm.CompressedImage(
                timestamp=stamp(now_us), frame_id=f"{name}/camera", data=buf.tobytes(), format="jpeg"), now_us)

    def _on_frame(self, robot: Robot, frame: np.ndarray, result) -> None:
        now_us = self.mission.clock.now_us
        ch = self._channels(robot.name)
        self._log_image(now_us, robot.name, frame)
        cubes, texts = [], []
        size = robot.mission.cfg.arena.cell_m / 4
        for d in result.detections:
            bearing = d.bearing_bau * (2 * math.pi / BAU_PER_TURN)
            r = d.range_mm / 1000.0
            px, py = r * math.cos(bearing), r * math.sin(bearing)
            colour = _DETECTION_COLOURS.get(d.cls, _DETECTION_COLOURS["robot"])
            cubes.append(fm.CubePrimitive(pose=planar_pose(px, py, bearing, z=size / 2),
                                          size=fm.Vector3(x=size, y=size, z=size),
                                          color=fm.Color(r=colour[0], g=colour[1], b=colour[2], a=0.9)))
            texts.append(fm.TextPrimitive(pose=planar_pose(px, py, 0.0, z=size * 1.5), billboard=True, font_size=12.0,
                                          scale_invariant=True, color=fm.Color(r=1.0, g=1.0, b=1.0, a=1.0),
                                          text=f"{d.cls} {d.range_mm} mm c{d.certainty}"))
        # the landmarks are drawn from where the phone believes it is: its estimate frame
        entity = fm.SceneEntity(timestamp=stamp(now_us), frame_id=f"{robot.name}/estimate",
                                id=f"{robot.name}/detections", cubes=cubes, texts=texts,
                                metadata=[fm.KeyValuePair(key="detections", value=str(len(result.detections))),
                                          fm.KeyValuePair(key="landmarks", value=str(len(result.landmarks())))])
        self._log(ch.detections, fm.SceneUpdate(entities=[entity]), now_us)

    def _on_controller(self, robot: Robot, msg: phonelink.Message) -> None:
        now_us = self.mission.clock.now_us
        try:
            kind = phonelink.MsgType(msg.type).name
        except ValueError:
            kind = f"type {msg.type}"
        level = fm.LogLevel.Warning if msg.type in (phonelink.MsgType.ALARM, phonelink.MsgType.ERROR) \
            else fm.LogLevel.Info
        detail = ""
        if msg.type == phonelink.MsgType.MOTION_DONE and len(msg.payload) >= 5:
            page, result, steps = phonelink.struct.unpack("<HBH", msg.payload[:5])
            detail = f" page {page} result {result} steps {steps}"
        elif msg.payload:
            detail = f" payload {msg.payload.hex()}"
        self._log(self.events, fm.Log(timestamp=stamp(now_us), level=level, name=robot.name,
                                      message=f"{robot.name}: {kind}{detail}"), now_us)

    def _on_team(self, now_us: int, robot: Robot, direction: str, data: bytes, peers: int) -> None:
        row: dict = {"robot": robot.name, "direction": direction, "bytes": len(data), "peers": peers}
        try:
            msg = team_codec.decode(data)
        except team_codec.TeamMessageError as exc:
            summary = f"undecodable ({exc})"
        else:
            row.update(sender=msg.sender, seq=msg.seq, cells=len(msg.cells), snapshot=msg.snapshot,
                       target=msg.target is not None, acks=len(msg.acks), pose_mm=list(msg.pose))
            target = from_phone_point(msg.target)
            summary = (f"seq {msg.seq} from robot {msg.sender}: {len(msg.cells)} cells"
                       f"{' (snapshot)' if msg.snapshot else ''}, pose {msg.pose[0]},{msg.pose[1]} mm"
                       + (f", target {target[0]:.2f},{target[1]:.2f} m" if target else ""))
        self._log(self._channels(robot.name).team, row, now_us)
        self._log(self.team_log, fm.Log(timestamp=stamp(now_us), level=fm.LogLevel.Info, name=robot.name,
                                        message=f"{robot.name} {direction} {len(data)} B"
                                                f"{f' to {peers} peer(s)' if direction == 'sent' else ''}: {summary}"),
                  now_us)

    @staticmethod
    def _grid_of(robot) -> np.ndarray:
        return robot.phone.map.grid

    def _counters(self, robot: Robot) -> dict:
        hw = robot.hw
        radio = hw.radio
        stats = {k: v for k, v in vars(robot.phone.stats).items() if isinstance(v, int)}
        return {"irda_phone": vars(hw.ir_phone.counters).copy(), "irda_chip": vars(hw.ir_chip.counters).copy(),
                "l2cap": radio.counters.as_dict() if radio is not None else {}, "phone": stats,
                "team": vars(robot.phone.team.counters).copy()}

    def _pace(self, now_us: int) -> None:
        """Live: keep simulated time at `live_speed` times the wall clock (sleep when ahead, never when behind)."""
        if self._wall0 is None:
            self._wall0 = time.monotonic()
        due = self._wall0 + (now_us - self._sim0_us) / 1e6 / self.live_speed
        ahead = due - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)


class WorldRecorder(RunRecorder):
    """`maslam world`: what the world process knows, on the same topics as `maslam run` where it knows them: the
    arena, each robot's reported map and the team map, true poses, the reported estimate and dead reckoning, the
    transforms, the camera frames the world rendered for each robot, and the counters the robots report. The
    particles, detections, servos, team messages and controller events live in the robot processes and are not
    here. The world runs on the wall clock already, so there is no pacing; robots get channels as they join."""

    def attach(self, world) -> None:  # noqa: ANN001 - sim.world_proc.World (that module imports this one's users)
        self.mission = world
        self._sim0_us = world.clock.now_us
        arena = world.cfg.arena
        self._log(self.arena_channel, grid_message(world.clock.now_us, arena.grid, arena.cell_m))
        self._write_settings(world.cfg)

    def tick(self, now_us: int) -> None:
        if (now_us // DEFAULT_TICK_US) % POSE_EVERY_TICKS:
            return
        transforms = []
        for robot in self.mission.robots:
            if robot.active:
                est, dr = from_phone_pose(robot.record.estimate), from_phone_pose(robot.record.dead_reckoning)
                self._log_poses(now_us, robot.name, robot.body.pose, est, dr)
                transforms += self._transforms(now_us, robot.name, robot.body, est)
        if transforms:
            self._log(self.tf, fm.FrameTransforms(transforms=transforms), now_us)
        if self.server is not None:
            self.server.broadcast_time(now_us * 1000)

    def frame(self, robot, now_us: int, image: np.ndarray) -> None:  # noqa: ANN001 - a RemoteRobot
        """A camera frame the world rendered for `robot` (what its phone will process)."""
        self._log_image(now_us, robot.name, image)

    @staticmethod
    def _grid_of(robot) -> np.ndarray:
        return robot.record.grid

    def _counters(self, robot) -> dict:
        return {"irda_phone": {}, "irda_chip": {}, "l2cap": {}, "phone": dict(robot.record.stats), "team": {}}


# RGB 0..1 of the detection cubes by class
_DETECTION_COLOURS = {"wall": (0.35, 0.35, 0.4), "gate": (1.0, 0.85, 0.1), "robot": (0.9, 0.3, 0.9)}


def _camera_quaternion(yaw: float, pitch: float) -> fm.Quaternion:
    """The camera's orientation in its robot's frame: a yaw (sway) then a nose-down pitch, x forward, z up."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    # q = q_yaw(z) * q_pitch(y); a nose-down pitch is a positive rotation about y (x forward, y left, z up)
    return fm.Quaternion(x=-sy * sp, y=cy * sp, z=sy * cp, w=cy * cp)
