"""The robot <-> world wire protocol of a multi-process mission: a small versioned binary codec and its Zenoh keys.

In `maslam run` the body reads the servo shafts and pushes back on them inside one process. When robots run as
their own OS processes (`maslam robot`, `maslam world`) that mechanical coupling, the camera and the
accelerometer become messages; this module is the only place that knows their bytes. Every message is

    "MW" | version u8 | kind u8 | seq u32 | payload        (little endian)

and `decode` checks magic, version, kind and the exact payload length of every kind, so a stray or truncated
sample is a `WireError` saying what and where, never a crash. Message boundaries come from Zenoh (one sample =
one message), so the codec needs no framing.

Keys (`<realm>` separates missions sharing a router):

    maslam/mission/<realm>/world             liveliness token of the world
    maslam/mission/<realm>/robot/<name>      liveliness token of each robot (joining, leaving, dying)
    maslam/mission/<realm>/up/<name>         robot -> world messages
    maslam/mission/<realm>/down/<name>       world -> robot messages
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from bridge.auth import Authenticator
from bridge.errors import ProtocolError

MAGIC = b"MW"
VERSION = 3  # 2: WELCOME carries the resampler; 3: and the method's features
HEADER = struct.Struct("<2sBBI")
JOINTS = 18
FRAME_W, FRAME_H = 176, 144
MAX_NAME = 64
_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_REALM_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
_FEATURE_RE = re.compile(r"^[a-z][a-z\-]{0,31}$")


class WireError(ProtocolError):
    """A world-link message that cannot be decoded (bad magic, version, kind or length)."""


class Kind(IntEnum):
    HELLO = 1  # robot -> world: I am <name>, I speak VERSION
    WELCOME = 2  # world -> robot: your index, the seed, the arena's size and start pose
    REFUSED = 3  # world -> robot: why not (mission full, name taken)
    DEPLOYED = 4  # world -> robot: your body is in the start cell at mission time t_us
    JOINTS = 5  # robot -> world: present positions of servos 1..18 each 8 ms tick, and the pose estimates
    TORQUES = 6  # world -> robot: external torque on each servo (N·m) from collisions
    ACCEL = 7  # world -> robot: one accelerometer sample (8-bit counts)
    FRAME_REQUEST = 8  # robot -> world: the phone is ready for a camera frame
    FRAME = 9  # world -> robot: the rendered camera frame (BGR, raw or PNG)
    NEIGHBOURS = 10  # world -> robot: distance to every other robot in the arena (Bluetooth link quality)
    REPORT = 11  # robot -> world: recency map, target and phone counters, for scoring
    END = 12  # world -> robot: end of mission (send a final report and stop)
    BYE = 13  # robot -> world: leaving now


# -- keys ------------------------------------------------------------------------------------------------------


def check_name(name: str, what: str = "robot name") -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise WireError(f"{what} {name!r}: use 1-{MAX_NAME} of A-Z a-z 0-9 _ . -")
    return name


def check_realm(realm: str) -> str:
    if not isinstance(realm, str) or not _REALM_RE.match(realm):
        raise WireError(f"realm {realm!r}: use 1-64 of A-Z a-z 0-9 _ -")
    return realm


def world_token(realm: str) -> str:
    return f"maslam/mission/{check_realm(realm)}/world"


def robot_token(realm: str, name: str) -> str:
    return f"maslam/mission/{check_realm(realm)}/robot/{check_name(name)}"


def up_key(realm: str, name: str) -> str:
    return f"maslam/mission/{check_realm(realm)}/up/{check_name(name)}"


def down_key(realm: str, name: str) -> str:
    return f"maslam/mission/{check_realm(realm)}/down/{check_name(name)}"


def name_from_key(key: str) -> str:
    """The robot name a key ends with (checked, so a foreign key cannot smuggle a bad name in)."""
    return check_name(str(key).rsplit("/", 1)[-1])


def robot_bdaddr(index: int) -> str:
    """The Bluetooth address of the robot deployed `index`-th (the same as in `maslam run`)."""
    if not 0 <= index < 255:
        raise WireError(f"robot index {index} out of 0..254")
    return f"00:02:EE:00:00:{index + 1:02X}"


# -- messages --------------------------------------------------------------------------------------------------

Pose = tuple[int, int, int]  # x_mm, y_mm, theta_bau (phone integers)
_POSE = struct.Struct("<iiH")


def _pack_pose(p: Pose) -> bytes:
    return _POSE.pack(int(p[0]), int(p[1]), int(p[2]) & 0xFFFF)


@dataclass
class Hello:
    name: str
    KIND = Kind.HELLO

    def payload(self) -> bytes:
        return check_name(self.name).encode()

    @classmethod
    def parse(cls, p: bytes) -> Hello:
        try:
            return cls(check_name(p.decode()))
        except UnicodeDecodeError:
            raise WireError("HELLO: name is not UTF-8") from None


POLICIES = ("paper", "coordinated")  # phone_app.explore target policies, by wire number
RESAMPLERS = ("select", "systematic")  # phone_app.localization resamplers, by wire number


@dataclass
class Welcome:
    index: int
    seed: int
    rows: int
    cols: int
    cell_mm: int
    start_pose: Pose
    agents: int
    phone_khz: int
    particles: int | None  # None: the robot's method's count (0 on the wire)
    policy: str = "paper"
    resampler: str = "select"
    # The phone camera's calibration (the lab measures it on the standing robot, `sim.mission.calibrated_camera`):
    # the world has the arena and the body to measure it with, the phone's vision needs it.
    camera_height_m: float = 0.32
    camera_pitch_deg: float = 20.0
    # The phone method's beyond-paper features that are on (names, phone_app.method), or None for the robot's
    # default method. On the wire after the fixed part: u16 length (0xFFFF = None), then the names comma-joined.
    features: tuple[str, ...] | None = None
    KIND = Kind.WELCOME
    _S = struct.Struct("<HqHHH10sHIHBBdd")
    _NONE = 0xFFFF

    def payload(self) -> bytes:
        if self.policy not in POLICIES:
            raise WireError(f"WELCOME: policy {self.policy!r} not one of {POLICIES}")
        if self.resampler not in RESAMPLERS:
            raise WireError(f"WELCOME: resampler {self.resampler!r} not one of {RESAMPLERS}")
        return self._S.pack(self.index, self.seed, self.rows, self.cols, self.cell_mm, _pack_pose(self.start_pose),
                            self.agents, self.phone_khz, self.particles or 0, POLICIES.index(self.policy),
                            RESAMPLERS.index(self.resampler), self.camera_height_m, self.camera_pitch_deg) \
            + self._features_payload()

    def _features_payload(self) -> bytes:
        if self.features is None:
            return struct.pack("<H", self._NONE)
        for name in self.features:
            if not _FEATURE_RE.match(name):
                raise WireError(f"WELCOME: feature name {name!r} is not lower-case letters and dashes")
        text = ",".join(self.features).encode()
        return struct.pack("<H", len(text)) + text

    @classmethod
    def parse(cls, p: bytes) -> Welcome:
        fixed = cls._S.size
        if len(p) < fixed + 2:
            raise WireError(f"WELCOME: {len(p)} bytes, expected at least {fixed + 2}")
        (n,) = struct.unpack_from("<H", p, fixed)
        if n == cls._NONE:
            _exact(p, fixed + 2, "WELCOME")
            features = None
        else:
            _exact(p, fixed + 2 + n, "WELCOME")
            text = p[fixed + 2:].decode("ascii", errors="replace")
            features = tuple(text.split(",")) if text else ()
            if any(not _FEATURE_RE.match(f) for f in features):
                raise WireError(f"WELCOME: bad feature list {text!r}")
        (index, seed, rows, cols, cell_mm, pose, agents, khz, particles, policy, resampler, height,
         pitch) = cls._S.unpack(p[:fixed])
        if rows == 0 or cols == 0 or cell_mm == 0:
            raise WireError(f"WELCOME: empty arena {rows}x{cols} cells of {cell_mm} mm")
        if khz == 0:
            raise WireError(f"WELCOME: phone clock {khz} kHz")
        if policy >= len(POLICIES):
            raise WireError(f"WELCOME: unknown policy {policy}")
        if resampler >= len(RESAMPLERS):
            raise WireError(f"WELCOME: unknown resampler {resampler}")
        if not (0.0 < height < 10.0 and -90.0 < pitch < 90.0):
            raise WireError(f"WELCOME: camera {height} m high pitched {pitch} deg is not a robot's camera")
        return cls(index, seed, rows, cols, cell_mm, _POSE.unpack(pose), agents, khz, particles or None,
                   POLICIES[policy], RESAMPLERS[resampler], height, pitch, features)


@dataclass
class Refused:
    reason: str
    KIND = Kind.REFUSED

    def payload(self) -> bytes:
        return self.reason.encode()[:1000]

    @classmethod
    def parse(cls, p: bytes) -> Refused:
        return cls(p.decode(errors="replace"))


@dataclass
class Deployed:
    t_us: int
    KIND = Kind.DEPLOYED
    _S = struct.Struct("<Q")

    def payload(self) -> bytes:
        return self._S.pack(self.t_us)

    @classmethod
    def parse(cls, p: bytes) -> Deployed:
        _exact(p, cls._S.size, "DEPLOYED")
        return cls(*cls._S.unpack(p))


@dataclass
class Joints:
    t_us: int
    positions: tuple[int, ...]  # servos 1..18
    estimate: Pose
    dead_reckoning: Pose
    KIND = Kind.JOINTS
    _S = struct.Struct(f"<Q{JOINTS}H10s10s")

    def payload(self) -> bytes:
        if len(self.positions) != JOINTS:
            raise WireError(f"JOINTS: need {JOINTS} positions, got {len(self.positions)}")
        return self._S.pack(self.t_us, *self.positions, _pack_pose(self.estimate), _pack_pose(self.dead_reckoning))

    @classmethod
    def parse(cls, p: bytes) -> Joints:
        _exact(p, cls._S.size, "JOINTS")
        t_us, *rest = cls._S.unpack(p)
        positions = tuple(rest[:JOINTS])
        bad = [(i + 1, v) for i, v in enumerate(positions) if v > 1023]
        if bad:
            raise WireError(f"JOINTS: servo {bad[0][0]} position {bad[0][1]} out of 0..1023")
        return cls(t_us, positions, _POSE.unpack(rest[JOINTS]), _POSE.unpack(rest[JOINTS + 1]))

    def as_bus_positions(self) -> list[int]:
        """Index = servo id, like `ServoBus.positions()` (index 0 unused)."""
        return [0, *self.positions]


@dataclass
class Torques:
    t_us: int
    torques_nm: tuple[float, ...]  # servos 1..18
    KIND = Kind.TORQUES
    _S = struct.Struct(f"<Q{JOINTS}f")

    def payload(self) -> bytes:
        return self._S.pack(self.t_us, *self.torques_nm)

    @classmethod
    def parse(cls, p: bytes) -> Torques:
        _exact(p, cls._S.size, "TORQUES")
        t_us, *torques = cls._S.unpack(p)
        if not all(np.isfinite(torques)):
            raise WireError("TORQUES: a torque is not finite")
        return cls(t_us, tuple(torques))

    @classmethod
    def from_dict(cls, t_us: int, torques: dict[int, float]) -> Torques:
        return cls(t_us, tuple(float(torques.get(sid, 0.0)) for sid in range(1, JOINTS + 1)))


@dataclass
class Accel:
    t_us: int
    sample: tuple[int, int, int]
    KIND = Kind.ACCEL
    _S = struct.Struct("<Qbbb")

    def payload(self) -> bytes:
        return self._S.pack(self.t_us, *self.sample)

    @classmethod
    def parse(cls, p: bytes) -> Accel:
        _exact(p, cls._S.size, "ACCEL")
        t_us, ax, ay, az = cls._S.unpack(p)
        return cls(t_us, (ax, ay, az))


@dataclass
class FrameRequest:
    request_id: int
    KIND = Kind.FRAME_REQUEST
    _S = struct.Struct("<I")

    def payload(self) -> bytes:
        return self._S.pack(self.request_id)

    @classmethod
    def parse(cls, p: bytes) -> FrameRequest:
        _exact(p, cls._S.size, "FRAME_REQUEST")
        return cls(*cls._S.unpack(p))


class FrameEncoding(IntEnum):
    RAW = 0  # 176 x 144 x 3 bytes, row-major BGR
    PNG = 1  # cv2.imencode(".png"): lossless; only ~1/3 smaller (sensor noise), for slow links between hosts


@dataclass
class Frame:
    request_id: int
    t_us: int
    encoding: FrameEncoding
    data: bytes
    KIND = Kind.FRAME
    _S = struct.Struct("<IQHHB")

    @classmethod
    def from_image(cls, request_id: int, t_us: int, image: np.ndarray, encoding: FrameEncoding) -> Frame:
        if image.shape != (FRAME_H, FRAME_W, 3) or image.dtype != np.uint8:
            raise WireError(f"FRAME: expected ({FRAME_H}, {FRAME_W}, 3) uint8, got {image.shape} {image.dtype}")
        if encoding == FrameEncoding.PNG:
            import cv2

            ok, buf = cv2.imencode(".png", image)
            if not ok:  # pragma: no cover - OpenCV failure
                raise WireError("FRAME: PNG encoding failed")
            return cls(request_id, t_us, encoding, buf.tobytes())
        return cls(request_id, t_us, FrameEncoding.RAW, np.ascontiguousarray(image).tobytes())

    def payload(self) -> bytes:
        return self._S.pack(self.request_id, self.t_us, FRAME_W, FRAME_H, int(self.encoding)) + self.data

    @classmethod
    def parse(cls, p: bytes) -> Frame:
        _at_least(p, cls._S.size, "FRAME")
        request_id, t_us, w, h, enc = cls._S.unpack_from(p)
        if (w, h) != (FRAME_W, FRAME_H):
            raise WireError(f"FRAME: size {w}x{h}, expected {FRAME_W}x{FRAME_H}")
        try:
            encoding = FrameEncoding(enc)
        except ValueError:
            raise WireError(f"FRAME: unknown encoding {enc}") from None
        data = bytes(p[cls._S.size:])
        if encoding == FrameEncoding.RAW:
            _exact(data, FRAME_W * FRAME_H * 3, "FRAME pixels")
        return cls(request_id, t_us, encoding, data)

    def image(self) -> np.ndarray:
        """The BGR frame (144, 176, 3) uint8; `WireError` if the PNG is not a frame of that size."""
        if self.encoding == FrameEncoding.RAW:
            return np.frombuffer(self.data, dtype=np.uint8).reshape(FRAME_H, FRAME_W, 3).copy()
        import cv2

        img = cv2.imdecode(np.frombuffer(self.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if img is None or img.shape != (FRAME_H, FRAME_W, 3):
            raise WireError(f"FRAME: PNG does not decode to a {FRAME_W}x{FRAME_H} BGR image")
        return img


@dataclass
class Neighbours:
    distances_m: dict[str, float]  # bdaddr -> metres
    KIND = Kind.NEIGHBOURS
    _ITEM = struct.Struct("<6sf")

    def payload(self) -> bytes:
        out = bytearray([len(self.distances_m)])
        for addr, d in self.distances_m.items():
            out += self._ITEM.pack(bytes.fromhex(addr.replace(":", "")), d)
        return bytes(out)

    @classmethod
    def parse(cls, p: bytes) -> Neighbours:
        _at_least(p, 1, "NEIGHBOURS")
        _exact(p, 1 + p[0] * cls._ITEM.size, "NEIGHBOURS")
        out = {}
        for i in range(p[0]):
            raw, d = cls._ITEM.unpack_from(p, 1 + i * cls._ITEM.size)
            if not np.isfinite(d) or d < 0:
                raise WireError(f"NEIGHBOURS: distance {d} is not a finite non-negative number")
            out[":".join(f"{b:02X}" for b in raw)] = float(d)
        return cls(out)


@dataclass
class Report:
    t_us: int
    final: bool
    grid: np.ndarray  # (rows, cols) uint8 recency map
    target: Pose | None
    stats: dict[str, int] = field(default_factory=dict)  # PhoneStats counters
    cycles: dict[str, int] = field(default_factory=dict)  # ARM9 budget totals per kernel
    KIND = Kind.REPORT
    _S = struct.Struct("<QBHHB10s")

    def payload(self) -> bytes:
        grid = np.ascontiguousarray(self.grid, dtype=np.uint8)
        rows, cols = grid.shape
        target = _pack_pose(self.target) if self.target is not None else bytes(10)
        out = bytearray(self._S.pack(self.t_us, int(self.final), rows, cols, self.target is not None, target))
        out += grid.tobytes()
        for table in (self.stats, self.cycles):
            out += _pack_table(table)
        return bytes(out)

    @classmethod
    def parse(cls, p: bytes) -> Report:
        _at_least(p, cls._S.size, "REPORT")
        t_us, final, rows, cols, has_target, target = cls._S.unpack_from(p)
        at = cls._S.size
        _at_least(p, at + rows * cols, "REPORT grid")
        if rows == 0 or cols == 0:
            raise WireError(f"REPORT: empty grid {rows}x{cols}")
        grid = np.frombuffer(p, dtype=np.uint8, count=rows * cols, offset=at).reshape(rows, cols).copy()
        at += rows * cols
        stats, at = _unpack_table(p, at, "REPORT stats")
        cycles, at = _unpack_table(p, at, "REPORT cycles")
        if at != len(p):
            raise WireError(f"REPORT: {len(p) - at} trailing bytes")
        return cls(t_us, bool(final), grid, _POSE.unpack(target) if has_target else None, stats, cycles)


@dataclass
class End:
    t_us: int
    KIND = Kind.END
    _S = struct.Struct("<Q")

    def payload(self) -> bytes:
        return self._S.pack(self.t_us)

    @classmethod
    def parse(cls, p: bytes) -> End:
        _exact(p, cls._S.size, "END")
        return cls(*cls._S.unpack(p))


@dataclass
class Bye:
    KIND = Kind.BYE

    def payload(self) -> bytes:
        return b""

    @classmethod
    def parse(cls, p: bytes) -> Bye:
        _exact(p, 0, "BYE")
        return cls()


Message = Hello | Welcome | Refused | Deployed | Joints | Torques | Accel | FrameRequest | Frame | Neighbours | \
    Report | End | Bye
_BY_KIND = {cls.KIND: cls for cls in (Hello, Welcome, Refused, Deployed, Joints, Torques, Accel, FrameRequest, Frame,
                                      Neighbours, Report, End, Bye)}


def encode(msg: Message, seq: int = 0) -> bytes:
    return HEADER.pack(MAGIC, VERSION, int(msg.KIND), seq & 0xFFFFFFFF) + msg.payload()


def seal(auth: Authenticator | None, key: str, data: bytes) -> bytes:
    """`data` sealed for Zenoh key `key` (the key is the MAC's context: a message sealed for one robot's down key
    does not open on another's); as it is with `auth` None (`--insecure`)."""
    return data if auth is None else auth.seal(data, key.encode())


def decode(data: bytes) -> tuple[int, Message]:
    """(seq, message) from one sample's bytes; `WireError` naming the problem otherwise."""
    data = bytes(data)
    if len(data) < HEADER.size:
        raise WireError(f"world-link message of {len(data)} bytes is shorter than its {HEADER.size}-byte header")
    magic, version, kind, seq = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise WireError(f"world-link message: bad magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise WireError(f"world-link message: version {version}, this build speaks {VERSION}")
    cls = _BY_KIND.get(kind)
    if cls is None:
        raise WireError(f"world-link message: unknown kind {kind}")
    return seq, cls.parse(data[HEADER.size:])


# -- helpers ---------------------------------------------------------------------------------------------------


def _exact(p: bytes, size: int, what: str) -> None:
    if len(p) != size:
        raise WireError(f"{what}: {len(p)} bytes, expected {size}")


def _at_least(p: bytes, size: int, what: str) -> None:
    if len(p) < size:
        raise WireError(f"{what}: {len(p)} bytes, expected at least {size}")


def _pack_table(table: dict[str, int]) -> bytes:
    out = bytearray([len(table)])
    if len(table) > 255:
        raise WireError(f"table of {len(table)} entries (at most 255)")
    for name, value in table.items():
        raw = name.encode()
        if not 1 <= len(raw) <= 64:
            raise WireError(f"table entry name {name!r}: 1-64 bytes")
        out += bytes([len(raw)]) + raw + struct.pack("<q", int(value))
    return bytes(out)


def _unpack_table(p: bytes, at: int, what: str) -> tuple[dict[str, int], int]:
    _at_least(p, at + 1, what)
    count = p[at]
    at += 1
    out = {}
    for _ in range(count):
        _at_least(p, at + 1, what)
        n = p[at]
        _at_least(p, at + 1 + n + 8, what)
        try:
            name = p[at + 1:at + 1 + n].decode()
        except UnicodeDecodeError:
            raise WireError(f"{what}: entry name is not UTF-8") from None
        if not name:
            raise WireError(f"{what}: empty entry name")
        (value,) = struct.unpack_from("<q", p, at + 1 + n)
        out[name] = value
        at += 1 + n + 8
    return out, at


# -- receiving -------------------------------------------------------------------------------------------------


@dataclass
class LinkCounters:
    """What arrived but could not be used, by failure."""

    undecodable: int = 0  # WireError from `decode`
    bad_key: int = 0  # sample on a key whose last chunk is not a robot name
    received: int = 0
    unauthenticated: int = 0  # unsigned, wrongly keyed, forged or replayed (the reason in `Inbox.auth.counters`)


class Inbox:
    """A Zenoh subscriber callback that files decoded messages for the owner's loop.

    Zenoh calls back on its own threads; the owner drains on its thread (`drain()`), so no other state is shared.
    `deque.append`/`popleft` are atomic, which is all the locking needed.
    """

    def __init__(self, auth: Authenticator | None = None) -> None:
        from collections import deque

        self.auth = auth  # None: `--insecure`, every well-formed sample is taken
        self._queue: deque[tuple[str, int, Message]] = deque()
        self.counters = LinkCounters()
        self.last_error: str | None = None

    def __call__(self, sample) -> None:
        key = str(sample.key_expr)
        try:
            name = name_from_key(key)
        except WireError as exc:
            self.counters.bad_key += 1
            self.last_error = str(exc)
            return
        data = sample.payload.to_bytes()
        if self.auth is not None:
            data = self.auth.open(data, key, key.encode())  # counters per key: one sender per key
            if data is None:
                self.counters.unauthenticated += 1
                self.last_error = f"from {name}: {self.auth.last_drop}"
                return
        try:
            seq, msg = decode(data)
        except WireError as exc:
            self.counters.undecodable += 1
            self.last_error = f"from {name}: {exc}"
            return
        self.counters.received += 1
        self._queue.append((name, seq, msg))

    def drain(self) -> list[tuple[str, int, Message]]:
        out = []
        while self._queue:
            out.append(self._queue.popleft())
        return out
