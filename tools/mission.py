"""A single-process mission: the world, N robots, one virtual clock.

Each robot is assembled here the way it is bolted together on the bench: 18 AX-12A servos on a Dynamixel bus
(Protocol 1.0 bytes through `LocalBusPort`), the controller firmware, an IrDA link on a real pty between the
controller's MCP2150 and the phone, the phone app, and a Bluetooth radio on its own Zenoh session. The only
non-wire coupling is mechanical: the body reads the servo shafts and pushes back on them.

Robots enter from the start cell one after another (sequential deployment, as in the paper), so all share one
origin. Everything runs on one `VirtualClock`, so the same seed gives the same metrics.
"""

from __future__ import annotations

import contextlib
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bridge import phonelink, zenoh_conf
from bridge.irda.link import Mcp2150Link, PhoneLink
from bridge.l2cap import BluetoothDevice
from bridge.ports import pty_pair
from bridge.stream import TapStream
from firmware_emu.bus import LocalBusPort, ServoBus
from firmware_emu.controller import Controller
from firmware_emu.motion.project_format import load_project
from firmware_emu.servo import AX12
from motions import default_motion_path
from phone_app.app import PhoneApp, PhoneConfig, clear_start_mm_for
from phone_app.vision import Vision
from tools import report
from world.accelerometer import Accelerometer
from world.arena import Arena
from world.body import Body
from world.clock import US_PER_S, VirtualClock
from world.render import ROBOT_COLOURS_BGR, CameraModel, render
from world.score import score_map, team_map

log = logging.getLogger(__name__)

ROBOT_NAMES = ["Rogue", "Storm", "Blaze", "Comet", "Dash", "Echo", "Flint", "Gale"]
TICK_US = 8_000
ACCEL_PERIOD_US = 10_000
SAMPLE_PERIOD_US = 1_000_000
BAU_PER_TURN = 65536
BLUR_PER_RAD_S = 0.5  # render blur 0..1 per rad/s of camera sway (2 rad/s = full 9 px kernel)


@dataclass
class MissionConfig:
    arena: Arena
    agents: int = 2
    minutes: float = 5.0
    seed: int = 0
    phone_mhz: float = 235.0
    particles: int = 100
    policy: str = "paper"
    deploy_interval_s: float = 5.0
    resampler: str = "select"  # the paper's select-with-replacement, or "systematic"
    bus_tap: object | None = None  # callable(robot_name, direction, bytes) to record servo-bus traffic
    irda_tap: object | None = None  # callable(robot_name, direction, bytes) to record the IrDA wire (pty) bytes
    leave: dict[str, float] = field(default_factory=dict)  # robot name -> time (s) it is switched off
    video_path: Path | None = None  # write an MP4 of the maps being built (one frame per simulated second)
    # Keep a run that has not covered every cluster by `minutes` going, up to this many simulated minutes, only to
    # time the cover; every other metric is taken at `minutes` (None = stop at `minutes`). A time to cover cut at
    # 5 minutes exists only for the runs that were quick, so comparing one robot's with a team's on the runs
    # where both finished in 5 minutes compares one robot's lucky runs with a team's ordinary ones.
    cover_minutes: float | None = None


def robot_name(i: int) -> str:
    return ROBOT_NAMES[i] if i < len(ROBOT_NAMES) else f"Robot{i + 1}"


def to_phone_pose(pose: tuple[float, float, float]) -> tuple[int, int, int]:
    x, y, th = pose
    return (int(round(x * 1000)), int(round(y * 1000)), int(round(th / (2 * math.pi) * BAU_PER_TURN)) % BAU_PER_TURN)


def from_phone_pose(pose) -> tuple[float, float, float]:
    return (pose[0] / 1000.0, pose[1] / 1000.0, (int(pose[2]) % BAU_PER_TURN) * 2 * math.pi / BAU_PER_TURN)


def calibrated_camera(motion_set, arena: Arena, nominal: CameraModel) -> CameraModel:
    """The phone's camera calibration, as a lab would do it: measured on the robot standing in its resting posture
    after a step (the servos' compliance lets the joints settle a unit or two off their goals, which tilts and
    lowers the camera: a third of a degree is a 3 % range error at 1.5 m)."""
    from bridge.stream import memory_pair

    bus = ServoBus([AX12(i) for i in range(1, 19)])
    phone_end, host = memory_pair("phone", "controller")
    controller = Controller(motion_set, LocalBusPort(bus), host, tick_us=TICK_US)
    body = Body("calibration", arena, arena.start_pose(), np.random.default_rng(0))
    phone_end.write(phonelink.play(1, motion_set.commands["forward"], 1).encode())
    done_at = None
    for k in range(5000):
        now = k * TICK_US
        controller.tick(now)
        bus.advance(TICK_US)
        body.update(now, bus.positions(), [])
        if done_at is None and any(m.type == phonelink.MsgType.MOTION_DONE
                                   for m in phonelink.MessageParser().feed(phone_end.read())):
            done_at = k
        if done_at is not None and k >= done_at + 60:  # half a second of standing still
            break
    _, _, z, _, pitch, _ = body.camera_pose()
    return CameraModel(width=nominal.width, height=nominal.height, hfov_deg=nominal.hfov_deg, mount_height_m=z,
                       pitch_down_deg=nominal.pitch_down_deg + math.degrees(pitch))


@dataclass
class RobotHardware:
    """What is bolted into one robot's body: 18 AX-12A servos on their bus, the controller, the IrDA link."""

    servos: list[AX12]
    bus: ServoBus
    bus_port: LocalBusPort
    controller: Controller
    pty_ends: tuple  # (phone end, MCP2150 end) of a real pty
    ir_phone: PhoneLink
    ir_chip: Mcp2150Link

    def close(self) -> None:
        for end in self.pty_ends:
            end.close()


def build_hardware(name: str, motion_set, seed: int, bus_tap=None, irda_tap=None) -> RobotHardware:
    """Assemble one robot's hardware; `bus_tap` / `irda_tap` (direction, bytes) see the servo bus / the IrDA wire."""
    servos = [AX12(i) for i in range(1, 19)]
    bus = ServoBus(servos)
    bus_port = LocalBusPort(bus, tap=bus_tap)
    pty_ends = pty_pair(f"{name}.phone", f"{name}.mcp2150")
    wires = list(pty_ends)
    if irda_tap is not None:
        wires = [TapStream(w, w.name, irda_tap) for w in wires]
    ir_phone = PhoneLink(wires[0], seed=seed)
    ir_chip = Mcp2150Link(wires[1], seed=seed + 50)
    controller = Controller(motion_set, bus_port, ir_chip.host, tick_us=TICK_US)
    return RobotHardware(servos, bus, bus_port, controller, pty_ends, ir_phone, ir_chip)


class Robot:
    """One assembled robot. Not deployed (not in the world) until `deploy()`."""

    def __init__(self, mission: Mission, index: int) -> None:
        cfg = mission.cfg
        self.index = index
        self.name = robot_name(index)
        self.mission = mission
        bus_tap = None if cfg.bus_tap is None else (lambda d, data, _n=self.name: cfg.bus_tap(_n, d, data))
        irda_tap = None if cfg.irda_tap is None else (lambda d, data, _n=self.name: cfg.irda_tap(_n, d, data))
        self.hw = build_hardware(self.name, mission.motion_set, cfg.seed * 100 + index, bus_tap, irda_tap)
        self.servos, self.bus, self.controller = self.hw.servos, self.hw.bus, self.hw.controller
        self.pty_ends, self.ir_phone, self.ir_chip = self.hw.pty_ends, self.hw.ir_phone, self.hw.ir_chip
        self.addr = f"00:02:EE:00:00:{index + 1:02X}"
        self.session = mission.stack.enter_context(zenoh_conf.open_session(listen=mission.endpoint_for(index),
                                                                           connect=mission.connect_for(index)))
        self.radio: BluetoothDevice | None = None  # switched on at deployment
        arena = cfg.arena
        start = to_phone_pose(arena.start_pose())
        self.phone = PhoneApp(PhoneConfig(
            robot_id=index, name=self.name, rows=arena.rows, cols=arena.cols, cell_mm=int(round(arena.cell_m * 1000)),
            start_pose=start, commands=mission.motion_set.commands, seed=cfg.seed * 1000 + index, mhz=cfg.phone_mhz,
            particles=cfg.particles, policy=cfg.policy, resampler=cfg.resampler,
            clear_start_mm=clear_start_mm_for(index, cfg.agents)), self.ir_phone, None, mission.vision)
        self.rng = np.random.default_rng([cfg.seed, index, 7])
        self.body: Body | None = None
        self.accel = Accelerometer(self.rng)
        self.deployed_at_us: int | None = None
        self.gone = False
        self.path_length_m = 0.0
        self.pose_errors: list[float] = []
        self.dr_errors: list[float] = []

    def deploy(self, now_us: int) -> None:
        cfg = self.mission.cfg
        self.body = Body(self.name, cfg.arena, cfg.arena.start_pose(), self.rng)
        self.deployed_at_us = now_us
        self.radio = BluetoothDevice(self.name, self.addr, self.session, clock=self.mission.clock,
                                     distance_m=self.mission.distance_between, seed=cfg.seed * 100 + self.index,
                                     realm=self.mission.realm)
        self.phone.attach_radio(self.radio)

    @property
    def active(self) -> bool:
        return self.body is not None and not self.gone

    def tick(self, now_us: int, others: list[tuple[float, float]]) -> None:
        self.ir_phone.pump(now_us)
        self.ir_chip.pump(now_us)
        self.controller.tick(now_us)
        self.bus.advance(TICK_US)
        x0, y0, _ = self.body.pose
        self.body.update(now_us, self.bus.positions(), others)
        x1, y1, _ = self.body.pose
        self.path_length_m += math.hypot(x1 - x0, y1 - y0)
        torques = self.body.joint_torques()
        for sid, servo in enumerate(self.servos, start=1):
            servo.external_torque_nm = torques.get(sid, 0.0)
        self.phone.tick(now_us)

    def close(self) -> None:
        if self.radio is not None:
            with contextlib.suppress(Exception):
                self.radio.close()
        self.hw.close()


class Mission:
    def __init__(self, cfg: MissionConfig) -> None:
        if cfg.agents < 1:
            raise ValueError(f"agents must be >= 1, got {cfg.agents}")
        self.cfg = cfg
        self.clock = VirtualClock()
        self.motion_set, _warnings = load_project(default_motion_path())
        self.camera = CameraModel()
        self.vision = Vision(calibrated_camera(self.motion_set, cfg.arena, self.camera))
        self.stack = contextlib.ExitStack()  # sessions and the socket folder, closed in reverse order
        self._dir = self.stack.enter_context(zenoh_conf.unix_socket_dir())
        self.realm = f"run{cfg.seed}"
        self.robots: list[Robot] = []
        for i in range(cfg.agents):
            self.robots.append(Robot(self, i))
        self.video = report.MapVideo(cfg.video_path) if cfg.video_path is not None else None
        self.coverage_curve: list[tuple[float, float]] = []
        self.time_to_cover_s: float | None = None
        self.frames_rendered = 0

    # -- Zenoh endpoints: robot 0 listens on a unix socket; the others connect to it and listen on their own
    def endpoint_for(self, index: int) -> str:
        return f"unixsock-stream/{self._dir / f'robot{index}.sock'}"

    def connect_for(self, index: int) -> list[str]:
        return [self.endpoint_for(j) for j in range(index)]

    def distance_between(self, addr_a: str, addr_b: str) -> float:
        bodies = {r.addr: r.body for r in self.robots if r.active}
        a, b = bodies.get(addr_a), bodies.get(addr_b)
        if a is None or b is None:
            return 1e9
        return math.hypot(a.pose[0] - b.pose[0], a.pose[1] - b.pose[1])

    # -- scheduling
    def _start_free(self) -> bool:
        sx, sy, _ = self.cfg.arena.start_pose()
        return all(math.hypot(r.body.pose[0] - sx, r.body.pose[1] - sy) > 0.3 for r in self.robots if r.active)

    def _tick(self) -> None:
        now = self.clock.now_us
        for robot in self.robots:
            if robot.body is None and not robot.gone:
                due = robot.index * self.cfg.deploy_interval_s * US_PER_S
                if now >= due and self._start_free():
                    robot.deploy(now)
            leave = self.cfg.leave.get(robot.name)
            if robot.active and leave is not None and now >= leave * US_PER_S:
                robot.gone = True
                robot.radio.close()
        active = [r for r in self.robots if r.active]
        for robot in active:
            others = [(o.body.pose[0], o.body.pose[1]) for o in active if o is not robot]
            robot.tick(now, others)

    def _accel_tick(self) -> None:
        for robot in self.robots:
            if robot.active:
                robot.phone.on_accel(robot.accel.sample(robot.body.accel_g()))

    def _frame_tick(self) -> None:
        now = self.clock.now_us
        for robot in self.robots:
            if not robot.active:
                continue
            phone = robot.phone
            if not phone.ready_for_frame(now):
                phone.frame_not_taken(now)
                continue
            others = [(o.body.pose[0], o.body.pose[1], ROBOT_COLOURS_BGR[o.index % len(ROBOT_COLOURS_BGR)])
                      for o in self.robots if o.active and o is not robot]
            x, y, z, yaw, pitch, roll = robot.body.camera_pose()
            pose = (x, y, z, yaw, self.camera.pitch_rad + pitch, roll)  # mounting pitch + gait sway
            blur = min(1.0, robot.body.camera_rate() * BLUR_PER_RAD_S)
            frame = render(self.cfg.arena, pose, others, robot.rng, blur=blur, camera=self.camera)
            self.frames_rendered += 1
            phone.on_frame(now, frame)

    def _sample(self) -> None:
        t = self.clock.now_s
        grids = [r.phone.map.grid for r in self.robots if r.body is not None]
        if grids:
            s = score_map(team_map(grids), self.cfg.arena)
            self.coverage_curve.append((t, s.coverage))
            if s.coverage >= 1.0 and self.time_to_cover_s is None:
                self.time_to_cover_s = t
        for r in self.robots:
            if r.active:
                est = from_phone_pose(r.phone.pf.estimate())
                r.pose_errors.append(math.hypot(est[0] - r.body.pose[0], est[1] - r.body.pose[1]))
                dr = from_phone_pose(r.phone.pf.dead_reckoning())
                r.dr_errors.append(math.hypot(dr[0] - r.body.pose[0], dr[1] - r.body.pose[1]))
        if self.video is not None:
            self.video.add(report.render_maps(self.cfg.arena, self.map_views()))

    def run(self, progress: bool = False) -> dict:
        end_us = int(self.cfg.minutes * 60 * US_PER_S)
        self.clock.every(TICK_US, self._tick)
        self.clock.every(ACCEL_PERIOD_US, self._accel_tick, start_us=ACCEL_PERIOD_US // 2)
        self.clock.every(self.robots[0].phone.cfg.frame_period_us, self._frame_tick, start_us=1000)
        self.clock.every(SAMPLE_PERIOD_US, self._sample, start_us=SAMPLE_PERIOD_US)
        seconds = int(math.ceil(end_us / US_PER_S))
        with tqdm(total=seconds, unit="sim s", disable=not progress, leave=False, desc="mission") as bar:
            for s in range(1, seconds + 1):
                self.clock.run_until(min(s * US_PER_S, end_us))
                bar.update(1)
        metrics = self.metrics()
        horizon_us = int((self.cfg.cover_minutes or 0) * 60 * US_PER_S)
        if horizon_us > end_us:
            s = end_us // US_PER_S  # on from the last whole second: the sample there may be the first past the end
            while self.time_to_cover_s is None and s * US_PER_S < horizon_us:
                s += 1
                self.clock.run_until(min(s * US_PER_S, horizon_us))
            metrics["time_to_cover_s"] = self.time_to_cover_s
            metrics["cover_horizon_s"] = horizon_us / US_PER_S
        return metrics

    def metrics(self) -> dict:
        cfg = self.cfg
        grids = [r.phone.map.grid for r in self.robots]
        team = score_map(team_map(grids), cfg.arena)
        per_robot = []
        for r in self.robots:
            own = score_map(r.phone.map.grid, cfg.arena)
            final = r.pose_errors[-1] if r.pose_errors else None
            st = r.phone.stats
            per_robot.append({
                "name": r.name,
                "accuracy_score": own.accuracy_score,
                "coverage": own.coverage,
                "pose_error_m": round(final, 4) if final is not None else None,
                "mean_pose_error_m": round(float(np.mean(r.pose_errors)), 4) if r.pose_errors else None,
                "dead_reckoning_error_m": round(float(np.mean(r.dr_errors)), 4) if r.dr_errors else None,
                "path_length_m": round(r.path_length_m, 3),
                "deployed_at_s": None if r.deployed_at_us is None else r.deployed_at_us / US_PER_S,
                "frames_offered": st.frames_offered,
                "frames_processed": st.frames_processed,
                "frames_dropped": st.frames_dropped_busy,
                "frames_skipped_stepping": st.frames_skipped_stepping,
                "vision_skipped_degraded": st.vision_skipped_degraded,
                "frames_not_mapped": st.frames_not_mapped,
                "particles_final": st.particles,
                "commands": st.commands_sent,
                "motions_done": st.motions_done,
                "alarms": st.alarms,
                "team_bytes_sent": st.team_bytes_sent,
                "team_bytes_per_s": round(st.team_bytes_sent / (cfg.minutes * 60), 2),
                "team_max_message_bytes": st.team_max_message,
                "cycles": dict(r.phone.budget.totals()),
            })
        return {
            "arena": cfg.arena.name,
            "agents": cfg.agents,
            "seed": cfg.seed,
            "sim_seconds": cfg.minutes * 60,
            "wall_seconds": None,
            "phone_mhz": cfg.phone_mhz,
            "policy": cfg.policy,
            "resampler": cfg.resampler,
            **team.as_dict(),
            "time_to_cover_s": self.time_to_cover_s,
            "cover_horizon_s": cfg.minutes * 60,
            "coverage_curve": [[t, round(c, 4)] for t, c in self.coverage_curve],
            "per_robot": per_robot,
        }

    def write_outputs(self, out: Path, metrics: dict) -> None:
        out = Path(out)
        report.write_json(out / "metrics.json", metrics)
        report.write_png(out / "map.png", report.render_maps(self.cfg.arena, self.map_views()))
        report.write_png(out / "coverage.png", report.coverage_plot(
            {"team": self.coverage_curve}, f"coverage, {self.cfg.agents} robot(s), {self.cfg.arena.name}"))

    def map_views(self) -> list[dict]:
        views = []
        for r in self.robots:
            views.append({
                "name": r.name, "grid": r.phone.map.grid,
                "estimate": from_phone_pose(r.phone.pf.estimate()) if r.body is not None else None,
                "truth": r.body.pose if r.body is not None else None,
                "target": None if r.phone.target is None else (r.phone.target[0] / 1000, r.phone.target[1] / 1000),
            })
        return views

    def close(self) -> None:
        if self.video is not None:
            self.video.close()
        for r in self.robots:
            r.close()
        self.stack.close()
