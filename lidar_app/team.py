"""LiDAR robots share their line landmarks: a compact wall message, and the merge of teammates' walls into a map.

The robots were deployed one after another from the same start cell, so their EKFs share one world frame (as the
humanoids' particle filters do) and a wall can be sent as its seen stretches in world coordinates. A robot sends
every wall its EKF holds, as segments, once per `SHARE_PERIOD_US`, over the same Bluetooth-over-Zenoh radio and
authenticated envelopes as the humanoids' team messages (bridge.l2cap, bridge.auth), on its own PSM.

Wire format, version 1, little endian:

    magic 'W' | version | sender u8 | seq u16 | part u8 | parts u8 | count u8
    | count x (x0, y0, x1, y1: i16 mm) | CRC-16/X-25 of all before, u16

A segment is oriented so that the obstacle is on its right (walking from p0 to p1): the free side, where the
robot saw it from, is on the left. More segments than fit one SDU are split into `parts` messages.

Merging (`TeamWalls.merge`): a received segment that lies on one of the robot's own walls (both endpoints within
`assoc_dist_m` of its line, the same face within `assoc_angle_rad`, like the EKF's association) adds nothing; one
that lies on a teammate's wall already merged extends that wall's stretches; anything else is a new teammate
wall. Teammates' walls go into the robot's map (`rasterise`), not into its EKF: their errors are not in its
covariance, and a filter that took them as measurements would be over-confident.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from bridge import crc
from bridge.errors import ProtocolError
from bridge.l2cap.constants import DEFAULT_MTU

MAGIC = 0x57  # 'W'
VERSION = 1
SHARE_PERIOD_US = 1_000_000  # us: a robot sends its walls once a second
MAX_SDU = DEFAULT_MTU        # bytes: one message is one L2CAP SDU, within the default MTU
LIDAR_TEAM_PSM = 0x1003      # the LiDAR robots' team channel (the humanoids' is phone_app.app.TEAM_PSM)
COORD_LIMIT_MM = 32_767      # i16

_HEAD = struct.Struct("<BBBHBBB")  # magic, version, sender, seq, part, parts, count
_SEG = struct.Struct("<hhhh")
_U16 = struct.Struct("<H")
PER_MESSAGE = (MAX_SDU - _HEAD.size - _U16.size) // _SEG.size

Segment = tuple[tuple[float, float], tuple[float, float]]  # metres, world frame, obstacle on the right


class WallMessageError(ProtocolError):
    """A wall message that is not one: says what is wrong and at which byte."""

    def __init__(self, what: str, offset: int, detail: str) -> None:
        super().__init__(f"wall message: {what} at byte {offset}: {detail}")
        self.what, self.offset = what, offset


@dataclass(frozen=True)
class WallMessage:
    sender: int
    seq: int
    part: int
    parts: int
    segments: list[Segment]


def _mm(v: float, what: str) -> int:
    mm = int(round(v * 1000.0))
    if not -COORD_LIMIT_MM <= mm <= COORD_LIMIT_MM:
        raise ValueError(f"{what} {v} m outside the i16 millimetre range")
    return mm


def encode(sender: int, seq: int, segments: Sequence[Segment]) -> list[bytes]:
    """The SDUs that carry `segments` (at least one, possibly with no segment)."""
    if not 0 <= sender < 255:
        raise ValueError(f"sender {sender} outside 0..254")
    chunks = [list(segments[i:i + PER_MESSAGE]) for i in range(0, len(segments), PER_MESSAGE)] or [[]]
    if len(chunks) > 255:
        raise ValueError(f"{len(segments)} segments need more than 255 messages")
    out = []
    for part, chunk in enumerate(chunks):
        body = bytearray(_HEAD.pack(MAGIC, VERSION, sender, seq & 0xFFFF, part, len(chunks), len(chunk)))
        for (x0, y0), (x1, y1) in chunk:
            body += _SEG.pack(_mm(x0, "x0"), _mm(y0, "y0"), _mm(x1, "x1"), _mm(y1, "y1"))
        body += _U16.pack(crc.x25(bytes(body)))
        out.append(bytes(body))
    return out


def decode(data: bytes) -> WallMessage:
    """One SDU back to segments; raises WallMessageError (and nothing else) for anything malformed."""
    data = bytes(data)
    if len(data) < _HEAD.size + _U16.size:
        raise WallMessageError("truncated", len(data), f"{len(data)} bytes, a message has at least "
                               f"{_HEAD.size + _U16.size}")
    if data[0] != MAGIC:
        raise WallMessageError("bad_magic", 0, f"0x{data[0]:02X}, expected 0x{MAGIC:02X}")
    if data[1] != VERSION:
        raise WallMessageError("bad_version", 1, f"version {data[1]}, this decoder speaks {VERSION}")
    (fcs,) = _U16.unpack_from(data, len(data) - 2)
    if crc.x25(data[:-2]) != fcs:
        raise WallMessageError("bad_crc", len(data) - 2, "CRC-16/X-25 mismatch")
    _m, _v, sender, seq, part, parts, count = _HEAD.unpack_from(data, 0)
    if sender == 255:
        raise WallMessageError("bad_field", 2, "sender id 255 is reserved")
    if parts == 0 or part >= parts:
        raise WallMessageError("bad_field", 5, f"part {part} of {parts}")
    expected = _HEAD.size + count * _SEG.size + _U16.size
    if len(data) != expected:
        raise WallMessageError("bad_length", len(data), f"{count} segments need {expected} bytes, got {len(data)}")
    segments = []
    for k in range(count):
        x0, y0, x1, y1 = _SEG.unpack_from(data, _HEAD.size + k * _SEG.size)
        segments.append(((x0 / 1000.0, y0 / 1000.0), (x1 / 1000.0, y1 / 1000.0)))
    return WallMessage(sender, seq, part, parts, segments)


def oriented(rho: float, alpha: float, s0: float, s1: float) -> Segment:
    """The stretch [s0, s1] of the wall line x·cos α + y·sin α = ρ (its obstacle beyond the line, along +n, as
    every EKF wall is: `EkfSlam.add_wall` makes α point from the robot to the wall), obstacle on the right."""
    c, s = math.cos(alpha), math.sin(alpha)
    a = (rho * c - s0 * s, rho * s + s0 * c)  # along the direction (−sin α, cos α): the obstacle (+n) is right
    b = (rho * c - s1 * s, rho * s + s1 * c)
    return a, b


def face_of(seg: Segment) -> tuple[float, float, float, float]:
    """(ρ, α, s0, s1) of a segment whose obstacle is on its right: the inverse of `oriented`."""
    (x0, y0), (x1, y1) = seg
    dx, dy = x1 - x0, y1 - y0
    length = math.hypot(dx, dy)
    if length == 0:
        raise ValueError("a segment of zero length")
    alpha = math.atan2(-dx, dy)  # n = (dy, -dx) / length: the right-hand normal
    c, s = math.cos(alpha), math.sin(alpha)
    rho = x0 * c + y0 * s
    return rho, alpha, -x0 * s + y0 * c, -x1 * s + y1 * c


@dataclass
class TeammateWall:
    rho: float
    alpha: float
    stretches: list[list[float]]
    senders: set[int] = field(default_factory=set)

    def segments(self) -> list[Segment]:
        return [oriented(self.rho, self.alpha, a, b) for a, b in self.stretches]


def _same_face(rho: float, alpha: float, seg: Segment, dist_m: float, angle_rad: float) -> bool:
    c, s = math.cos(alpha), math.sin(alpha)
    if any(abs(p[0] * c + p[1] * s - rho) >= dist_m for p in seg):
        return False
    _, a2, _, _ = face_of(seg)
    return abs((a2 - alpha + math.pi) % (2.0 * math.pi) - math.pi) <= angle_rad


def _add_stretch(stretches: list[list[float]], a: float, b: float, join_m: float) -> list[list[float]]:
    merged: list[list[float]] = []
    for s0, s1 in sorted(stretches + [[min(a, b), max(a, b)]]):
        if merged and s0 <= merged[-1][1] + join_m:
            merged[-1][1] = max(merged[-1][1], s1)
        else:
            merged.append([s0, s1])
    return merged


class TeamWalls:
    """The walls a robot has from its teammates, merged, beside the walls of its own EKF."""

    def __init__(self, assoc_dist_m: float, assoc_angle_rad: float) -> None:
        self.assoc_dist_m, self.assoc_angle_rad = assoc_dist_m, assoc_angle_rad
        self.walls: list[TeammateWall] = []
        self.received = 0     # segments received
        self.own = 0          # ... that were on one of the robot's own walls
        self.extended = 0     # ... that extended a teammate's wall already merged (saw more of it)
        self.added = 0        # ... that were a new wall

    def merge(self, sender: int, segments: Iterable[Segment], own_walls: Sequence[tuple[float, float]]) -> None:
        """Merge a teammate's segments; `own_walls` are (ρ, α) of the robot's own EKF walls."""
        for seg in segments:
            if math.dist(*seg) < 1e-6:
                continue
            self.received += 1
            if any(_same_face(rho, alpha, seg, self.assoc_dist_m, self.assoc_angle_rad) for rho, alpha in own_walls):
                self.own += 1
                continue
            for w in self.walls:
                if _same_face(w.rho, w.alpha, seg, self.assoc_dist_m, self.assoc_angle_rad):
                    c, s = math.cos(w.alpha), math.sin(w.alpha)
                    a, b = (-p[0] * s + p[1] * c for p in seg)
                    grown = _add_stretch(w.stretches, a, b, self.assoc_dist_m)
                    if grown != w.stretches:
                        w.stretches = grown
                        self.extended += 1
                    w.senders.add(sender)
                    break
            else:
                rho, alpha, a, b = face_of(seg)
                self.walls.append(TeammateWall(rho, alpha, [[min(a, b), max(a, b)]], {sender}))
                self.added += 1

    def segments(self) -> list[Segment]:
        return [seg for w in self.walls for seg in w.segments()]


def rasterise(segments: Iterable[Segment], rows: int, cols: int, cell_m: float, push_m: float = 0.01) -> np.ndarray:
    """Cells the segments' obstacles occupy: points every quarter cell along each segment, pushed `push_m` to its
    right (into the obstacle, as the occupancy grid counts a return), on the arena grid (row 0 north)."""
    out = np.zeros((rows, cols), dtype=bool)
    for (x0, y0), (x1, y1) in segments:
        length = math.hypot(x1 - x0, y1 - y0)
        if length == 0:
            continue
        nx, ny = (y1 - y0) / length, -(x1 - x0) / length
        n = max(2, int(math.ceil(length / (0.25 * cell_m))) + 1)
        t = np.linspace(0.0, 1.0, n)
        xs = x0 + t * (x1 - x0) + push_m * nx
        ys = y0 + t * (y1 - y0) + push_m * ny
        inside = (xs >= 0) & (ys >= 0) & (xs < cols * cell_m) & (ys < rows * cell_m)
        c = np.floor(xs[inside] / cell_m).astype(np.intp)
        r = rows - 1 - np.floor(ys[inside] / cell_m).astype(np.intp)
        out[r, c] = True
    return out
