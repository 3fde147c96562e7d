"""A single-process mission: the world, N robots, one virtual clock.

Each robot is built by `sim.assembly` (servos, bus, controller, IrDA link on a real pty, phone, and a Bluetooth
radio on its own Zenoh session) and lives in the world as a `sim.embodiment.Embodiment` (body, accelerometer,
camera). The only non-wire coupling is mechanical: the body reads the servo shafts and pushes back on them.

Robots enter from the start cell one after another (sequential deployment, as in the paper), so all share one
origin. Everything runs on one `VirtualClock`, so the same seed gives the same metrics.
"""

from __future__ import annotations

import contextlib
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from bridge import phonelink, zenoh_conf
from bridge.auth import MissionKey
from bridge.l2cap.windowed import WindowedNetwork
from bridge.stream import memory_pair
from bridge.world_link import robot_bdaddr
from firmware_emu.bus import LocalBusPort, ServoBus
from firmware_emu.controller import Controller
from firmware_emu.motion.playback import DEFAULT_TICK_US, SharedPlans
from firmware_emu.motion.project_format import load_project
from firmware_emu.servo import AX12
from motions import default_motion_path
from phone_app import method
from phone_app.budget import PHONE_MHZ
from sim.assembly import SERVOS, LinkFaults, RobotSpec, build_robot
from sim.embodiment import Embodied, Embodiment, StepTap, body_colour
from sim.metrics import Judged, Scoreboard
from sim.phone_units import to_phone_pose
from sim.streams import calibration_generator
from world.arena import Arena
from world.body import Body
from world.clock import US_PER_S, VirtualClock
from world.render import CameraModel

log = logging.getLogger(__name__)

TICK_US = DEFAULT_TICK_US  # the controller's tick: everything mechanical and electronic advances in these steps
ACCEL_PERIOD_US = 10_000  # the LIS302DL's 100 Hz output rate
SAMPLE_PERIOD_US = 1_000_000  # scoring, pose errors and the video: once a simulated second
# The lockstep window (docs/speed.md): robots meet only at its boundaries. A robot's camera and collisions see the
# others where they were at the last boundary, a radio frame or presence change reaches a teammate at the next
# boundary at the earliest, and deployments are decided there. The same in one process and in `--procs N`, so
# both give the same metrics. Five ticks: 1 s (the sample period) is a whole number of windows.
WINDOW_US = 5 * TICK_US


@dataclass
class MissionConfig:
    arena: Arena
    agents: int = 2
    minutes: float = 5.0
    seed: int = 0
    phone_mhz: float = float(PHONE_MHZ)
    particles: int | None = None  # None: the method's count (300 with `more-particles`, the paper's 100 without)
    policy: str = "paper"
    deploy_interval_s: float = 5.0
    resampler: str = "select"  # the paper's select-with-replacement, or "systematic"
    bus_tap: object | None = None  # callable(robot_name, direction, bytes) to record servo-bus traffic
    irda_tap: object | None = None  # callable(robot_name, direction, bytes) to record the IrDA wire (pty) bytes
    step_tap: StepTap | None = None  # callable(robot_name, StepEvent) for every completed step of a body
    links: str = "memory"  # the IrDA wire: "memory" (in-process bytes, the fast default) or "pty" (sim.assembly)
    leave: dict[str, float] = field(default_factory=dict)  # robot name -> time (s) it is switched off
    video_path: Path | None = None  # write an MP4 of the maps being built (one frame per simulated second)
    # Keep a run that has not covered every cluster by `minutes` going, up to this many simulated minutes, only to
    # time the cover; every other metric is taken at `minutes` (None = stop at `minutes`). A time to cover cut at
    # 5 minutes exists only for the runs that were quick, so comparing one robot's with a team's on the runs
    # where both finished in 5 minutes compares one robot's lucky runs with a team's ordinary ones.
    cover_minutes: float | None = None
    # A `sim.record.RunRecorder` (or anything with attach/tick/sample): called at the tick and the sample, reads
    # the robots, changes nothing. The caller closes it after the mission.
    recorder: object | None = None
    faults: LinkFaults | None = None  # IrDA and radio faults for the whole mission (docs/faults.md)
    # The method's beyond-paper features that are on (phone_app.method.resolve); None = the default method.
    features: frozenset[str] | None = None
    # The paper's protocol: stop at 100 % coverage or at `minutes`, whichever comes first (metrics then taken at
    # the stop). Off: run the full `minutes`, so every run's map is judged after the same time.
    stop_when_covered: bool = False


def calibrated_camera(motion_set, arena: Arena, nominal: CameraModel) -> CameraModel:
    """The phone's camera calibration, as a lab would do it: measured on the robot standing in its resting posture
    after a step (the servos' compliance lets the joints settle a unit or two off their goals, which tilts and
    lowers the camera: a third of a degree is a 3 % range error at 1.5 m)."""
    bus = ServoBus([AX12(i) for i in range(1, SERVOS + 1)])
    phone_end, host = memory_pair("phone", "controller")
    controller = Controller(motion_set, LocalBusPort(bus), host, tick_us=TICK_US)
    body = Body("calibration", arena, arena.start_pose(), calibration_generator())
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


class Robot(Embodied):
    """One robot of the mission: its assembly (electronics and phone) and its embodiment (body, sensors, truth).
    Not in the world until `deploy()`."""

    def __init__(self, mission: Mission, index: int) -> None:
        cfg = mission.cfg
        spec = mission.spec_for(index)
        self.index = index
        self.name = spec.robot_name
        self.mission = mission
        bus_tap = None if cfg.bus_tap is None else (lambda d, data, _n=self.name: cfg.bus_tap(_n, d, data))
        irda_tap = None if cfg.irda_tap is None else (lambda d, data, _n=self.name: cfg.irda_tap(_n, d, data))
        self.hw = build_robot(spec, mission.motion_set, bus_tap, irda_tap, mission.plans)
        self.phone, self.addr = self.hw.phone, self.hw.addr
        self.bus, self.controller, self.ir_wire_ends = self.hw.bus, self.hw.controller, self.hw.ir_wire_ends
        self.session = mission.stack.enter_context(zenoh_conf.open_session(
            listen=mission.endpoint_for(index), connect=mission.connect_for(index),
            allow_remote=mission.allow_remote))
        self.embodiment = Embodiment(index, self.name, cfg.arena, spec.streams, cfg.step_tap)

    @property
    def radio(self):  # noqa: ANN201 - bridge.l2cap.BluetoothDevice or None
        return self.hw.radio

    def deploy(self, now_us: int) -> None:
        self.embodiment.deploy(now_us)
        self.hw.switch_radio_on(self.session, self.mission.realm, self.mission.distance_between,
                                clock=self.mission.clock, key=self.mission.key, windowed=self.mission.network)

    def tick(self, now_us: int, others: list[tuple[float, float]]) -> None:
        """One tick; `others` are the other robots' positions at the last window boundary."""
        hw = self.hw
        hw.tick_hardware(now_us)
        embodiment = self.embodiment
        embodiment.move(now_us, hw.bus.positions(), others)  # hw.joint_positions(), one call fewer
        body = embodiment.body
        hw.set_joint_torques(body.joint_torques() if body.pushed else None)  # None: zeros, as the mapping says
        self.phone.tick(now_us)

    def judged(self) -> Judged:
        return Judged(self.embodiment, self.hw.record())

    def close(self) -> None:
        self.hw.close()


class _Halt(Exception):
    """Raised by the stop check (a clock event) to leave the clock's loop at a tick boundary."""


@dataclass
class Seen:
    """A robot as every robot of the run saw it at the last window boundary."""

    deployed: bool = False
    gone: bool = False
    x: float = 0.0
    y: float = 0.0

    @property
    def active(self) -> bool:
        return self.deployed and not self.gone


class LocalExchange:
    """The window exchange of a run in one process: its own report is everyone's."""

    def gather(self, report: dict) -> list[dict]:
        return [report]

    def release(self, reports: list[dict], next_boundary_us: int, records: bool) -> None:
        return None

    def finish(self, reports: list[dict]) -> list[dict]:
        return []


class Mission:
    interrupted = False

    def __init__(self, cfg: MissionConfig, local: list[int] | None = None, exchange=None,  # noqa: ANN001
                 placement=None, key: MissionKey | None = None) -> None:
        """`local`: the robots this process runs (default all); `exchange` and `placement` come from
        `sim.lockstep` for a run over several processes (default: one process, robots on unix sockets)."""
        if cfg.agents < 1:
            raise ValueError(f"agents must be >= 1, got {cfg.agents}")
        self.cfg = cfg
        self.local = list(range(cfg.agents)) if local is None else sorted(local)
        self.exchange = exchange if exchange is not None else LocalExchange()
        self.placement = placement
        self.allow_remote = bool(getattr(placement, "allow_remote", False))
        self.clock = VirtualClock()
        self.motion_set, _warnings = load_project(default_motion_path())
        self.plans = SharedPlans()  # the robots walk the same gait: a step planned once serves every controller
        self.camera = CameraModel()
        self.phone_camera = calibrated_camera(self.motion_set, cfg.arena, self.camera)
        self.stack = contextlib.ExitStack()  # sessions and the socket folder, closed in reverse order
        self._dir = self.stack.enter_context(zenoh_conf.unix_socket_dir())
        self.realm = f"run{cfg.seed}"
        # A fresh random key per run (never from the seeded streams): it changes only the radio's trailer bytes,
        # so the same seed still gives the same metrics (tests/sim/test_security.py).
        self.key = key if key is not None else MissionKey.generate()
        self.network = WindowedNetwork(self.realm, {robot_bdaddr(i): i for i in range(cfg.agents)}, WINDOW_US)
        self.seen = [Seen() for _ in range(cfg.agents)]
        self._deploy_at: dict[int, int] = {}
        self.robots: list[Robot] = []
        for i in self.local:
            self.robots.append(Robot(self, i))
        # Robots run by other processes, as the scoring sees them (sim.lockstep.RemoteRobot); none in one process.
        self.remote: dict[int, object] = {}
        if len(self.local) < cfg.agents:
            from sim.lockstep import RemoteRobot

            self.remote = {i: RemoteRobot(self.spec_for(i)) for i in range(cfg.agents) if i not in self.local}
        self.remote_faults: list[dict] = []
        self.score = Scoreboard(cfg.arena, cfg.video_path)
        self.frames_rendered = 0
        self.recorder = cfg.recorder
        if self.recorder is not None:
            self.recorder.attach(self)

    def spec_for(self, index: int) -> RobotSpec:
        cfg, arena = self.cfg, self.cfg.arena
        return RobotSpec(index=index, agents=cfg.agents, seed=cfg.seed, rows=arena.rows, cols=arena.cols,
                         cell_mm=int(round(arena.cell_m * 1000)), start_pose=to_phone_pose(arena.start_pose()),
                         camera=self.phone_camera, tick_us=TICK_US, phone_mhz=cfg.phone_mhz,
                         particles=cfg.particles, policy=cfg.policy, resampler=cfg.resampler, links=cfg.links,
                         faults=cfg.faults, features=cfg.features)

    @property
    def time_to_cover_s(self) -> float | None:
        return self.score.time_to_cover_s

    @property
    def coverage_curve(self) -> list[tuple[float, float]]:
        return self.score.coverage_curve

    # -- Zenoh endpoints: robot 0 listens on a unix socket; the others connect to it and listen on their own
    def endpoint_for(self, index: int) -> str:
        if self.placement is not None:
            return self.placement.listen_for(index)
        return f"unixsock-stream/{self._dir / f'robot{index}.sock'}"

    def connect_for(self, index: int) -> list[str]:
        if self.placement is not None:
            return self.placement.connect_for(index)
        return [self.endpoint_for(j) for j in range(index)]

    def distance_between(self, addr_a: str, addr_b: str) -> float:
        """How far apart two radios are, where the robots were at the last window boundary (1e9: not out)."""
        a, b = self.network.robot_of.get(addr_a), self.network.robot_of.get(addr_b)
        if a is None or b is None or not self.seen[a].active or not self.seen[b].active:
            return 1e9
        return math.hypot(self.seen[a].x - self.seen[b].x, self.seen[a].y - self.seen[b].y)

    # -- scheduling
    def _tick(self) -> None:
        now = self.clock.now_us
        deploy_at, leave_at = self._deploy_at, self.cfg.leave
        for robot in self.robots:
            embodiment = robot.embodiment
            if embodiment.body is None and not embodiment.gone and deploy_at.get(robot.index) == now:
                robot.deploy(now)
            if leave_at:  # robots switched off at set times (none in a plain run)
                leave = leave_at.get(robot.name)
                if robot.active and leave is not None and now >= leave * US_PER_S:
                    embodiment.gone = True
                    robot.hw.radio.close()
        others = self._others
        for robot in self.robots:
            embodiment = robot.embodiment
            if embodiment.body is not None and not embodiment.gone:  # `robot.active`
                robot.tick(now, others[robot.index])
        if self.recorder is not None:
            self.recorder.tick(now)

    def _accel_tick(self) -> None:
        for robot in self.robots:
            if robot.active:
                robot.phone.on_accel(robot.embodiment.accel_sample())

    def _frame_tick(self) -> None:
        now = self.clock.now_us
        for robot in self.robots:
            if not robot.active:
                continue
            phone = robot.phone
            if not phone.ready_for_frame(now):
                phone.frame_not_taken(now)
                continue
            painted = [(s.x, s.y, body_colour(i)) for i, s in enumerate(self.seen) if s.active and i != robot.index]
            frame = robot.embodiment.frame_painted(self.camera, painted)
            self.frames_rendered += 1
            phone.on_frame(now, frame)

    def judged(self) -> list[Judged]:
        """Every robot of the run in index order: this process's as they are, the others' from their reports."""
        local = {r.index: r for r in self.robots}
        return [local[i].judged() if i in local else self.remote[i].judged() for i in range(self.cfg.agents)]

    def _sample(self) -> None:
        self.score.sample(self.clock.now_s, self.judged())
        if self.recorder is not None:
            self.recorder.sample(self.clock.now_us)

    # -- the window exchange (the same in one process and over several: sim.lockstep)
    def start_clock(self) -> None:
        """The periodic work of this process's robots, on its clock, and the first deployment (at time 0)."""
        self.apply_window([], self.clock.now_us)
        self.clock.every(TICK_US, self._tick)
        self.clock.every(ACCEL_PERIOD_US, self._accel_tick, start_us=ACCEL_PERIOD_US // 2)
        self.clock.every(self.robots[0].phone.cfg.frame_period_us, self._frame_tick, start_us=1000)

    def window_report(self, records: bool) -> dict:
        """What this process's robots did in the window just run: where they are, what their radios did, and
        (`records`) what scoring needs of them."""
        report = {"robots": [[r.index, r.body is not None, r.embodiment.gone, *(r.embodiment.xy if r.body else
                                                                                (0.0, 0.0))] for r in self.robots],
                  "radio": self.network.take_outbox()}
        if records:
            from sim.lockstep import robot_record

            report["records"] = [robot_record(r) for r in self.robots]
        return report

    def apply_window(self, reports: list[dict], boundary_us: int) -> None:
        """At a window boundary, every process's reports: where everyone is, the radio releases due from the
        boundary on, and whether the next robot enters the arena now."""
        for report in reports:
            for index, deployed, gone, x, y in report["robots"]:
                self.seen[index] = Seen(deployed, gone, x, y)
            for index, record in ((rec["index"], rec) for rec in report.get("records", ())):
                if index in self.remote:
                    self.remote[index].update(record)
        self.network.apply([item for report in reports for item in report["radio"]], boundary_us)
        # What each robot's body sees of the others until the next boundary (`seen` changes only here).
        self._others = {r.index: [(s.x, s.y) for i, s in enumerate(self.seen) if s.active and i != r.index]
                        for r in self.robots}
        for i, seen in enumerate(self.seen):  # sequential deployment: robot i after robot i-1
            if seen.deployed or seen.gone or i in self._deploy_at:
                continue
            if boundary_us >= i * self.cfg.deploy_interval_s * US_PER_S and start_cell_free_at(
                    self.cfg.arena, [(s.x, s.y) for s in self.seen if s.active]):
                self._deploy_at[i] = boundary_us
            break

    def run(self, progress: bool = False, stop=None) -> dict:  # noqa: ANN001 - a threading.Event or StopOnSignals
        """The mission to `cfg.minutes` (and on to `cover_minutes` for the time to cover only). With `stop` (an
        Event, e.g. `sim.signals.StopOnSignals`), a set Event ends it at the next 8 ms tick: the metrics are taken
        at the time reached, with `"interrupted": true`."""
        try:
            return self._run(progress, stop)
        except _Halt:
            log.info("mission interrupted at %.2f simulated s", self.clock.now_s)
            self.interrupted = True
            reached_us = max(self.clock.now_us, TICK_US)  # at least one tick: rates divide by the time
            metrics = self.metrics(reached_us / US_PER_S / 60)
            metrics["sim_seconds"] = self.clock.now_us / US_PER_S
            metrics["interrupted"] = True
            return metrics

    def _run(self, progress: bool, stop) -> dict:  # noqa: ANN001
        end_us = int(self.cfg.minutes * 60 * US_PER_S)
        horizon_us = int((self.cfg.cover_minutes or 0) * 60 * US_PER_S)
        self.start_clock()
        metrics = None
        phase_end = end_us
        boundary = 0
        records = True
        with tqdm(total=int(math.ceil(end_us / US_PER_S)), unit="sim s", disable=not progress, leave=False,
                  desc="mission", mininterval=0.5) as bar:
            while True:
                boundary = min(boundary + WINDOW_US, phase_end)
                self.clock.run_before(boundary)
                # This process's own records are never read here (its robots are scored as they are; only the
                # workers' records fill `remote`), so the report carries none: a robot's grid in hex every second.
                reports = self.exchange.gather(self.window_report(False))
                self.apply_window(reports, boundary)
                if boundary % SAMPLE_PERIOD_US == 0:
                    self._sample()
                    if metrics is None:
                        bar.update(1)
                covered = self.score.time_to_cover_s is not None
                if stop is not None and stop.is_set():
                    self._finish(reports)
                    raise _Halt
                if metrics is None and (boundary >= end_us or (self.cfg.stop_when_covered and covered
                                                                and boundary % SAMPLE_PERIOD_US == 0)):
                    end_us = boundary
                    metrics = self.metrics(end_us / (60 * US_PER_S))
                    if self.cfg.stop_when_covered:
                        metrics["stopped_when_covered"] = covered
                    if horizon_us <= end_us:
                        break
                    phase_end = horizon_us
                elif metrics is not None and (covered or boundary >= horizon_us):
                    break
                nxt = min(boundary + WINDOW_US, phase_end)
                records = nxt % SAMPLE_PERIOD_US == 0 or nxt == phase_end
                self.exchange.release(reports, nxt, records)
        self._finish(reports)
        if self.cfg.faults is not None:  # with the other processes' shares, which come with their last word
            metrics["faults"] = self.fault_counters()
        if horizon_us > end_us:
            metrics["time_to_cover_s"] = self.score.time_to_cover_s
            metrics["cover_horizon_s"] = horizon_us / US_PER_S
        return metrics

    def _finish(self, reports: list[dict]) -> None:
        """The run ends at this boundary: the other processes' last word (their robots' records and fault
        counters), before the metrics are taken."""
        for final in self.exchange.finish(reports):
            for record in final.get("records", ()):
                self.remote[record["index"]].update(record)
            if final.get("faults") is not None:
                self.remote_faults.append(final["faults"])

    def final_report(self) -> dict:
        """A worker's last word (sim.lockstep): its robots' records and its share of the fault counters."""
        from sim.lockstep import robot_record

        return {"records": [robot_record(r) for r in self.robots],
                "faults": self.fault_counters() if self.cfg.faults is not None else None}

    def metrics(self, minutes: float | None = None) -> dict:
        """metrics.json as of now; `minutes` the simulated time run (default the configured minutes)."""
        metrics = self.score.metrics(self.judged(), mission_settings(self.cfg),
                                     self.cfg.minutes if minutes is None else minutes)
        if self.cfg.faults is not None:  # only under faults: a plain run's metrics.json keeps its keys
            metrics["faults"] = self.fault_counters()
        return metrics

    def fault_counters(self) -> dict:
        """What the faults did and what the links did about them, summed over the robots (docs/faults.md)."""
        out = {"irda_ber": self.cfg.faults.irda_ber, "irda_burst_rate": self.cfg.faults.irda_burst_rate,
               "radio_loss": self.cfg.faults.radio_loss, "irda_bits_flipped": 0, "irda_bursts": 0,
               "sir_crc_errors": 0, "irlap_retransmissions": 0, "irlap_rej": 0, "radio_link_drops": 0,
               "radio_reconnects": 0, "team_messages_sent": 0, "team_messages_received": 0, "team_bad_crc": 0}
        for r in self.robots:
            hw = r.hw
            if hw.wire_faults is not None:
                out["irda_bits_flipped"] += hw.wire_faults.counters.bits_flipped
                out["irda_bursts"] += hw.wire_faults.counters.bursts
            for link in (hw.ir_phone, hw.ir_chip):
                out["sir_crc_errors"] += link.rx.counters.rx_crc_errors
                out["irlap_retransmissions"] += link.counters.retransmissions
                out["irlap_rej"] += link.counters.rej_sent
            phone = r.phone
            out["team_messages_sent"] += phone.team.counters.sent
            out["team_messages_received"] += phone.team.counters.received
            out["team_bad_crc"] += phone.team.counters.bad_crc
            if r.radio is not None:
                out.setdefault("radio_air_us", 0)
                out.setdefault("radio_air_nominal_us", 0)
                out["radio_air_us"] += r.radio.air_time_us
                out["radio_air_nominal_us"] += r.radio.air_time_nominal_us
            if phone.mesh is not None:
                out["radio_reconnects"] += phone.mesh.retries
                out["radio_link_drops"] += phone.mesh.links_lost
        for part in self.remote_faults:  # the other processes' robots (sim.lockstep), summed the same way
            for name, value in part.items():
                if name not in ("irda_ber", "irda_burst_rate", "radio_loss"):
                    out[name] = out.get(name, 0) + value
        return out

    def write_outputs(self, out: Path, metrics: dict) -> None:
        self.score.write_outputs(out, metrics, self.judged(), coverage_title(self.cfg))

    def map_views(self) -> list[dict]:
        return self.score.map_views(self.judged())

    @property
    def has_video(self) -> bool:
        """A video file was written (a run stopped before its first sample has none)."""
        video = self.score.video
        return video is not None and video.frames > 0

    def close(self) -> None:
        self.score.close()
        for r in self.robots:
            r.close()
        self.stack.close()


def mission_settings(cfg: MissionConfig) -> dict:
    """The head of metrics.json: what the run was."""
    features = method.profile(method.MASLAM) if cfg.features is None else cfg.features
    return {"arena": cfg.arena.name, "agents": cfg.agents, "seed": cfg.seed, "phone_mhz": cfg.phone_mhz,
            "policy": cfg.policy, "resampler": cfg.resampler, "method": method.label(features),
            "features": [n for n in method.NAMES if n in features]}


def coverage_title(cfg: MissionConfig) -> str:
    return f"coverage, {cfg.agents} robot(s), {cfg.arena.name}"


def start_cell_free(arena: Arena, robots: list[Embodiment]) -> bool:
    """Sequential deployment: the next robot enters only when no active robot is within 0.3 m of the start."""
    return start_cell_free_at(arena, [r.xy for r in robots if r.active])


def start_cell_free_at(arena: Arena, positions: list[tuple[float, float]]) -> bool:
    """`start_cell_free` from the active robots' positions."""
    sx, sy, _ = arena.start_pose()
    return all(math.hypot(x - sx, y - sy) > 0.3 for x, y in positions)
