"""One robot as its own OS process: servos, bus, controller, IrDA link, phone app and radio; the body is remote.

The robot is built by `sim.assembly.build_robot`, the function `maslam run` uses: 18 AX-12A servos on a Dynamixel
bus, the controller firmware, the IrDA link on a real pty between the MCP2150 and the phone, the phone app, and a
Bluetooth radio (`BluetoothDevice` in wall time) on this process's Zenoh session. Only the mechanical coupling,
the camera and the accelerometer cross to the world, as world-link
messages (`bridge/world_link.py`): present joint positions out each 8 ms tick, external torques, accelerometer
samples and camera frames (on request, when the phone is ready for one) in; the recency map, target and phone
counters go out once a second for scoring.

Life of the process: say HELLO until the world WELCOMEs it (the world may start later), build the robot with the
arena and index the world gave, wait to be DEPLOYED, run in wall time on mission time, and on END send a final
report and BYE. If the world's liveliness ends, stop.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque

import zenoh

from bridge import world_link as wl
from bridge.auth import Authenticator, MissionKey
from bridge.errors import LinkError
from firmware_emu.motion.project_format import load_project
from motions import default_motion_path
from phone_app import method
from phone_app.app import PhoneApp
from sim.assembly import AssembledRobot, RobotSpec, build_robot
from sim.mission import SAMPLE_PERIOD_US, TICK_US
from world.clock import VirtualClock, run_paced
from world.render import CameraModel

log = logging.getLogger(__name__)

HELLO_PERIOD_S = 0.5
FRAME_TIMEOUT_US = 500_000  # a frame request unanswered this long is given up (the world may have moved on)
FAR_M = 1e9  # distance to a teammate the world has not placed near us: out of radio range
NEVER_US = 1 << 62


class JoinError(LinkError):
    """The world refused this robot, never answered, or left."""


class RobotProcess:
    """The robot's side of the world link; `run()` returns when the mission ends or `stop` is set."""

    def __init__(self, session: zenoh.Session, name: str, realm: str = "maslam", seed: int | None = None,
                 stop: threading.Event | None = None, join_timeout_s: float = 60.0,
                 key: MissionKey | None = None) -> None:
        self.session = session
        self.name = wl.check_name(name)
        self.realm = wl.check_realm(realm)
        self.seed_override = seed
        self.stop = stop or threading.Event()
        self.join_timeout_s = join_timeout_s
        # The mission key seals the world link and the team radio alike (bridge.auth); None = `--insecure`.
        self.key = key
        self.auth = None if key is None else Authenticator(key)
        self.inbox = wl.Inbox(self.auth)
        self.world_present = False
        self.world_lost = False
        self.ended = False
        self.distances: dict[str, float] = {}
        self.torques: tuple[float, ...] = (0.0,) * wl.JOINTS
        self.welcome: wl.Welcome | None = None
        self.deployed_at_us: int | None = None
        self.frames_received = 0
        self._seq = 0
        self._frame_wait: tuple[int, int] | None = None  # (request id, asked at)
        self._next_request = 1
        self._stack = contextlib.ExitStack()
        self._world_events: deque[bool] = deque()
        self._backlog: list[wl.Message] = []  # arrived in the same batch as the message that ended a phase
        # Reliable and blocking: the body's steps are read from every tick's joint positions, none may be dropped.
        self._up_key = wl.up_key(realm, name)
        self._publisher = session.declare_publisher(self._up_key, reliability=zenoh.Reliability.RELIABLE,
                                                    congestion_control=zenoh.CongestionControl.BLOCK)
        self._stack.callback(self._publisher.undeclare)
        sub = session.declare_subscriber(wl.down_key(realm, name), self.inbox)
        self._stack.callback(sub.undeclare)
        live = session.liveliness().declare_subscriber(wl.world_token(realm), self._on_world, history=True)
        self._stack.callback(live.undeclare)
        token = session.liveliness().declare_token(wl.robot_token(realm, name))
        self._stack.callback(token.undeclare)
        self.hw: AssembledRobot | None = None
        self.phone: PhoneApp | None = None

    # -- link

    def _on_world(self, sample: zenoh.Sample) -> None:
        self._world_events.append(sample.kind == zenoh.SampleKind.PUT)

    def _world_presence(self) -> None:
        while self._world_events:
            present = self._world_events.popleft()
            if self.world_present and not present:
                self.world_lost = True
            self.world_present = present

    def _take(self) -> list[wl.Message]:
        """Messages not yet handled: those left over by the previous phase first, then new arrivals."""
        out = self._backlog + [msg for _name, _seq, msg in self.inbox.drain()]
        self._backlog = []
        return out

    def send(self, msg: wl.Message) -> None:
        self._seq += 1
        self._publisher.put(wl.seal(self.auth, self._up_key, wl.encode(msg, self._seq)))

    # -- joining

    def join(self) -> wl.Welcome:
        deadline = time.monotonic() + self.join_timeout_s
        next_hello = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now > deadline:
                raise JoinError(f"no world answered in realm {self.realm!r} within {self.join_timeout_s:g} s")
            if now >= next_hello:
                self.send(wl.Hello(self.name))
                next_hello = now + HELLO_PERIOD_S
            messages = self._take()
            for i, msg in enumerate(messages):
                if isinstance(msg, wl.Refused):
                    raise JoinError(f"the world refused {self.name}: {msg.reason}")
                if isinstance(msg, wl.Welcome):
                    self._backlog = messages[i + 1:]
                    self.welcome = msg
                    self._assemble(msg)
                    return msg
            self.stop.wait(0.01)
        raise JoinError("stopped before joining")

    def _assemble(self, w: wl.Welcome) -> None:
        """The robot of `maslam run`, built by the same function, with the index, seed and arena the world gave."""
        seed = w.seed if self.seed_override is None else self.seed_override
        self.index = w.index
        self.motion_set, _warnings = load_project(default_motion_path())
        spec = RobotSpec(index=w.index, agents=w.agents, seed=seed, rows=w.rows, cols=w.cols, cell_mm=w.cell_mm,
                         start_pose=w.start_pose, tick_us=TICK_US, phone_mhz=w.phone_khz / 1000,
                         particles=w.particles, policy=w.policy, resampler=w.resampler, name=self.name,
                         features=None if w.features is None else frozenset(method.check_names(w.features)),
                         camera=CameraModel(mount_height_m=w.camera_height_m, pitch_down_deg=w.camera_pitch_deg))
        self.hw = build_robot(spec, self.motion_set)
        self._stack.callback(self.hw.close)
        self.addr, self.phone = self.hw.addr, self.hw.phone
        log.info("%s assembled as robot %d (%s)", self.name, self.index, self.addr)

    def _switch_radio_on(self) -> None:
        """As in `maslam run`, the phone joins the team (radio on, presence announced) when the robot is deployed."""
        self.hw.switch_radio_on(self.session, self.realm, self._distance, key=self.key)

    def _distance(self, addr_a: str, addr_b: str) -> float:
        other = addr_b if addr_a == self.addr else addr_a
        return self.distances.get(other, FAR_M)

    # -- running

    def wait_deployed(self) -> bool:
        """Block until DEPLOYED (True) or END / world lost / stop (False)."""
        while not self.stop.is_set():
            self._world_presence()
            if self.world_lost:
                return False
            messages = self._take()
            for i, msg in enumerate(messages):
                if isinstance(msg, wl.Deployed):
                    self._backlog = messages[i + 1:]
                    self.deployed_at_us = msg.t_us
                    self._switch_radio_on()
                    return True
                if isinstance(msg, wl.End):
                    self.ended = True
                    return False
            self.stop.wait(0.005)
        return False

    def run(self) -> None:
        """From deployment to END (or stop): the 8 ms loop on mission time, paced by the wall clock."""
        self.clock = VirtualClock(start_us=self.deployed_at_us)
        start = self.clock.now_us
        self.clock.every(TICK_US, self._tick)
        self.clock.every(self.phone.cfg.frame_period_us, self._frame_tick, start_us=start + 1000)
        self.clock.every(SAMPLE_PERIOD_US, self._report_tick, start_us=start + SAMPLE_PERIOD_US // 2)
        self._done = threading.Event()
        halt = _AnyEvent(self.stop, self._done)
        lag = run_paced(self.clock, NEVER_US, halt)
        if lag > 50_000:
            log.warning("%s ran up to %.0f ms behind the wall clock", self.name, lag / 1000)

    def _tick(self) -> None:
        now = self.clock.now_us
        self._handle_inbox(now)
        if self.ended or self.world_lost:
            self._done.set()
            return
        self.hw.tick_hardware(now)
        self.hw.set_torques(self.torques)
        positions = self.hw.joint_positions()[1:]
        pf = self.phone.pf
        self.send(wl.Joints(now, tuple(positions), pf.estimate(), pf.dead_reckoning()))
        self.phone.tick(now)

    def _handle_inbox(self, now: int) -> None:
        self._world_presence()
        for msg in self._take():
            if isinstance(msg, wl.Torques):
                self.torques = msg.torques_nm
            elif isinstance(msg, wl.Accel):
                self.phone.on_accel(msg.sample)
            elif isinstance(msg, wl.Frame):
                if self._frame_wait is not None and msg.request_id == self._frame_wait[0]:
                    self._frame_wait = None
                    try:
                        image = msg.image()
                    except wl.WireError as exc:
                        log.warning("%s: %s", self.name, exc)
                        continue
                    self.frames_received += 1
                    self.phone.on_frame(now, image)
            elif isinstance(msg, wl.Neighbours):
                self.distances = msg.distances_m
            elif isinstance(msg, wl.End):
                self.ended = True
            elif isinstance(msg, wl.Welcome | wl.Deployed):
                pass  # repeats of what we already know
            else:
                log.warning("%s: unexpected %s from the world", self.name, msg.KIND.name)

    def _frame_tick(self) -> None:
        now = self.clock.now_us
        if self._frame_wait is not None:
            if now - self._frame_wait[1] < FRAME_TIMEOUT_US:
                return  # one frame in flight at a time
            log.warning("%s: frame %d not answered", self.name, self._frame_wait[0])
            self._frame_wait = None
        if self.phone.ready_for_frame(now):
            request = self._next_request
            self._next_request += 1
            self._frame_wait = (request, now)
            self.send(wl.FrameRequest(request))
        else:
            self.phone.frame_not_taken(now)

    def _report_tick(self) -> None:
        self.send(self.make_report(final=False))

    def make_report(self, final: bool) -> wl.Report:
        rec = self.hw.record()
        now = self.clock.now_us if hasattr(self, "clock") else 0
        return wl.Report(now, final, rec.grid, rec.target, rec.stats, rec.cycles)

    def finish(self) -> None:
        """Final report (if the world is still there) and BYE."""
        if self.phone is not None and not self.world_lost:
            self.send(self.make_report(final=True))
        if not self.world_lost:
            self.send(wl.Bye())

    def auth_summary(self) -> str:
        """`dropped=N` per link (world link, radio): forged ENDs and radio frames are counted here."""
        if self.auth is None:
            return "insecure"
        radio = self.hw.radio.auth.counters.dropped if self.hw and self.hw.radio and self.hw.radio.auth else 0
        return f"world_link_dropped={self.auth.counters.dropped} radio_dropped={radio}"

    def close(self) -> None:
        self._stack.close()


class _AnyEvent:
    """`run_paced` stops on one Event; the robot stops on either of two."""

    def __init__(self, *events: threading.Event) -> None:
        self.events = events

    def is_set(self) -> bool:
        return any(e.is_set() for e in self.events)

    def wait(self, timeout: float) -> bool:
        return self.events[0].wait(timeout) or self.is_set()
