"""One robot, assembled the way it is bolted together on the bench, from one `RobotSpec`.

18 AX-12A servos on a Dynamixel bus (Protocol 1.0 bytes through `LocalBusPort`), the controller firmware, an IrDA
link on a real pty between the controller's MCP2150 and the phone, the phone app, and (switched on at
deployment) a Bluetooth radio on a Zenoh session. The single-process mission and `maslam robot` both build their
robots here, so the two kinds of run cannot drift apart; every random stream comes from `sim.streams`.

The only non-wire coupling is mechanical and is left to the caller: it reads `joint_positions()` into the body
and hands the body's reaction torques back with `set_torques()`.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from bridge.auth import Authenticator, MissionKey
from bridge.irda.faults import WireFaults
from bridge.irda.link import Mcp2150Link, PhoneLink
from bridge.l2cap import BluetoothDevice
from bridge.l2cap.link_model import LinkModel
from bridge.ports import pty_pair
from bridge.stream import TapStream, memory_pair
from bridge.world_link import robot_bdaddr
from firmware_emu.bus import LocalBusPort, ServoBus
from firmware_emu.controller import Controller
from firmware_emu.motion.model import MotionSet
from firmware_emu.motion.playback import SharedPlans
from firmware_emu.servo import AX12
from phone_app import method
from phone_app.app import PhoneApp, PhoneConfig, clear_start_mm_for
from phone_app.budget import PHONE_MHZ
from phone_app.vision import Vision
from sim.embodiment import body_colour, paint_hue
from sim.metrics import PhoneRecord
from sim.phone_units import PhonePose
from sim.streams import RobotStreams, robot_streams
from world.render import CameraModel

ROBOT_NAMES = ["Rogue", "Storm", "Blaze", "Comet", "Dash", "Echo", "Flint", "Gale"]
SERVOS = 18  # a Bioloid humanoid: IDs 1..18
LINKS = ("pty", "memory")  # what carries the IrDA wire (RobotSpec.links)
Tap = Callable[[str, bytes], None]  # (direction, bytes)


def robot_name(i: int) -> str:
    return ROBOT_NAMES[i] if i < len(ROBOT_NAMES) else f"Robot{i + 1}"


@dataclass(frozen=True)
class LinkFaults:
    """Faults a whole mission runs under, through the existing models: `bridge.irda.faults.WireFaults` on the
    phone <-> controller infrared wire (bit errors, bursts of garbage, both directions, seeded per robot from
    `sim.streams`), and `bridge.l2cap.link_model.LinkModel.base_loss` on every radio link (a lost baseband packet
    is retransmitted: latency, and the link is dropped when nothing gets through for the supervision timeout)."""

    irda_ber: float = 0.0
    irda_burst_rate: float = 0.0  # probability that a burst of 2..16 garbage bytes starts at a byte
    radio_loss: float = 0.0

    def __post_init__(self) -> None:
        for name in ("irda_ber", "irda_burst_rate"):
            if not 0.0 <= getattr(self, name) <= 0.1:
                raise ValueError(f"{name} {getattr(self, name)} outside 0..0.1")
        if not 0.0 <= self.radio_loss <= 0.95:
            raise ValueError(f"radio_loss {self.radio_loss} outside 0..0.95")

    def link_model(self) -> LinkModel:
        return LinkModel(base_loss=self.radio_loss, edge_loss=max(LinkModel.edge_loss, self.radio_loss))


@dataclass(frozen=True)
class RobotSpec:
    """Everything that decides how one robot is built and behaves; the mission or the world's WELCOME gives it."""

    index: int
    agents: int
    seed: int
    rows: int
    cols: int
    cell_mm: int
    start_pose: PhonePose
    camera: CameraModel  # the phone's calibrated camera model
    tick_us: int
    phone_mhz: float = float(PHONE_MHZ)
    particles: int | None = None  # None: the method's count; a number wins over it
    policy: str = "paper"
    resampler: str = "select"
    name: str | None = None  # default: robot_name(index)
    # The phone <-> MCP2150 IrDA wire: a real pty ("pty"), or an in-process byte pipe ("memory") carrying the
    # same SIR bytes without the kernel round trip. Both deliver exactly what was written, so a run gives the same
    # metrics either way (tests/sim/test_mission.py); the pty is for putting a sniffer or a real device on it.
    links: str = "pty"
    faults: LinkFaults | None = None  # wire faults on the IrDA link and the radio (`maslam run --irda-ber ...`)
    # The method's beyond-paper features that are on (phone_app.method); None = the default method, all of them.
    features: frozenset[str] | None = None

    @property
    def robot_name(self) -> str:
        return self.name or robot_name(self.index)

    @property
    def streams(self) -> RobotStreams:
        return robot_streams(self.seed, self.index)


class AssembledRobot:
    """The robot's electronics and software: servos, bus, controller, IrDA link, phone and (later) its radio."""

    def __init__(self, spec: RobotSpec, motion_set: MotionSet, bus_tap: Tap | None = None,
                 irda_tap: Tap | None = None, plans: SharedPlans | None = None) -> None:
        """`plans`: the planned steps the controllers of one mission share (None: the robot's own)."""
        self.spec = spec
        self.name = spec.robot_name
        self.index = spec.index
        self.addr = robot_bdaddr(spec.index)
        streams = spec.streams
        self.servos = [AX12(i) for i in range(1, SERVOS + 1)]
        self._torques_zero = True  # every servo's external torque is 0.0 (`set_joint_torques`)
        self.bus = ServoBus(self.servos)
        self.bus_port = LocalBusPort(self.bus, tap=bus_tap)
        if spec.links not in LINKS:
            raise ValueError(f"links {spec.links!r}: choose from {', '.join(LINKS)}")
        pair = pty_pair if spec.links == "pty" else memory_pair
        self.ir_wire_ends = pair(f"{self.name}.phone", f"{self.name}.mcp2150")
        wires = list(self.ir_wire_ends)
        self.wire_faults: WireFaults | None = None
        if spec.faults is not None and (spec.faults.irda_ber or spec.faults.irda_burst_rate):
            self.wire_faults = WireFaults(seed=streams.int_seed("irda_wire"), ber=spec.faults.irda_ber,
                                          burst_rate=spec.faults.irda_burst_rate)
            wires = [self.wire_faults.wrap(w) for w in wires]  # what each end writes is corrupted
        if irda_tap is not None:
            wires = [TapStream(w, w.name, irda_tap) for w in wires]
        self.ir_phone = PhoneLink(wires[0], seed=streams.int_seed("irda_phone"))
        self.ir_chip = Mcp2150Link(wires[1], seed=streams.int_seed("irda_chip"))
        self.controller = Controller(motion_set, self.bus_port, self.ir_chip.host, tick_us=spec.tick_us,
                                     plans=plans)
        features = method.profile(method.MASLAM) if spec.features is None else spec.features
        cfg = method.apply(PhoneConfig(
            robot_id=spec.index, name=self.name, rows=spec.rows, cols=spec.cols, cell_mm=spec.cell_mm,
            start_pose=spec.start_pose, commands=motion_set.commands, seed=streams.int_seed("phone"),
            mhz=spec.phone_mhz, policy=spec.policy, resampler=spec.resampler,
            clear_start_mm=clear_start_mm_for(spec.index, spec.agents),
            team_hues=tuple(paint_hue(body_colour(i)) for i in range(spec.agents))), features)
        if spec.particles is not None:  # an explicit count wins over the method's
            cfg = dataclasses.replace(cfg, particles=spec.particles)
        self.phone = PhoneApp(cfg, self.ir_phone, None, Vision(spec.camera, method.vision_params(features)))
        self.radio: BluetoothDevice | None = None
        self._radio_seed = streams.int_seed("radio")

    def switch_radio_on(self, session, realm: str, distance_m: Callable[[str, str], float], clock=None,
                        key: MissionKey | None = None, windowed=None) -> None:  # noqa: ANN001
        """At deployment the phone joins the team: radio on, presence announced (`clock` None = wall time).
        With the mission `key` every radio frame is sealed and checked (bridge.auth); None is `--insecure`.
        `windowed` (a `bridge.l2cap.windowed.WindowedNetwork`): the lockstep team radio of `sim.mission`."""
        faults = self.spec.faults
        self.radio = BluetoothDevice(self.name, self.addr, session, clock=clock, distance_m=distance_m,
                                     seed=self._radio_seed, realm=realm,
                                     link_model=faults.link_model() if faults is not None else None,
                                     auth=None if key is None else Authenticator(key), windowed=windowed)
        self.phone.attach_radio(self.radio)

    def tick_hardware(self, now_us: int) -> None:
        """One 8 ms tick of what is under the phone: the IrDA pumps, the controller, the servos' physics."""
        self.ir_phone.pump(now_us)
        self.ir_chip.pump(now_us)
        self.controller.tick(now_us)
        self.bus.advance(self.spec.tick_us)

    def joint_positions(self) -> list[int]:
        """Present positions indexed by servo id (index 0 unused), as the body reads the shafts."""
        return self.bus.positions()

    def set_joint_torques(self, torques: Mapping[int, float] | None) -> None:
        """`set_torques` from {servo id: torque} as the body gives them (an id not there: no torque; None or an
        empty mapping: no torque on any).

        The assembly owns its servos' external torques (nothing else sets them), so zeros are handed over only
        when the last torques handed over were not all zeros: on the usual tick (nothing pushes on the body) the
        servos already hold 0.0, which is what setting it again would leave."""
        servos = self.servos
        if not torques:
            if self._torques_zero:
                return
            for servo in servos:
                servo.external_torque_nm = 0.0
            self._torques_zero = True
            return
        get = torques.get
        for sid, servo in enumerate(servos, 1):
            servo.external_torque_nm = get(sid, 0.0)
        self._torques_zero = False

    def set_torques(self, torques: Sequence[float]) -> None:
        """External torque on each servo (ids 1..18 in order), from the body pushing back."""
        for servo, torque in zip(self.servos, torques, strict=True):
            servo.external_torque_nm = torque
        self._torques_zero = False

    def record(self) -> PhoneRecord:
        """What the phone says about itself, for scoring and for the world process's REPORT."""
        phone = self.phone
        stats = {name: value for name, value in vars(phone.stats).items() if isinstance(value, int)}
        return PhoneRecord(phone.reported_map(), phone.pf.estimate(), phone.pf.dead_reckoning(), phone.target, stats,
                           dict(phone.budget.totals()))

    def close(self) -> None:
        if self.radio is not None:
            with contextlib.suppress(Exception):
                self.radio.close()
        for end in self.ir_wire_ends:
            end.close()


def build_robot(spec: RobotSpec, motion_set: MotionSet, bus_tap: Tap | None = None,
                irda_tap: Tap | None = None, plans: SharedPlans | None = None) -> AssembledRobot:
    return AssembledRobot(spec, motion_set, bus_tap, irda_tap, plans)
