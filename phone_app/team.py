"""Team messages between phones: a compact binary codec, the paper's recency merge, and the teammates table.

The paper (section 5.3) sends pose, landmarks and target "encoded such that the size of each message is as small
as possible", merges each received landmark through the recency rule and tracks the nearest other robot; nobody
waits for anybody. One message is one L2CAP SDU, so it must never exceed the peer's MTU (default 672).

Wire format, version 2 or 3, little endian (docs/team.md has the rationale and measured sizes):

    magic 'T' | version | flags | sender | seq u16 | rows u8 | cols u8 | pose (x i16 mm, y i16 mm, theta u16 bau)
    | [spread u8, if flags.SPREAD (version 3 only)] | [target pose, if flags.HAS_TARGET]
    | n_acks u8 | n_acks x (peer u8, seq u16, mask u16)
    | encoding u8 | [count u16, landmark block, [gate bits, if flags.GATE_BITS]] | CRC-16/X-25 of all before, u16

Landmarks are (cell index = row * cols + col, recency) pairs, only the cells that changed since what each live
peer acknowledged, plus a periodic full snapshot. Two block encodings, the smaller is chosen per message:
GAPS (a LEB128 varint gap before each index, then the values) wins for scattered changes, BITMAP (first index,
bitmap length, bitmap, values) wins when changes are dense. Gate bits (one per listed landmark) keep the wall/gate
class. A whole 16x16 map always fits in one message (worst case: every cell, target, 15 acks, gate bits = 423
bytes); bigger maps are split across messages by priority (landmarks appearing or vanishing first).

Acks are selective: (highest seq heard from that peer, bitmask of the 16 before it). The sender keeps a log of
what each recent message carried, so a lost message's cells become "not known by that peer" and are sent again.
"""

from __future__ import annotations

import enum
import logging
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from bridge import crc
from bridge.errors import ProtocolError
from bridge.l2cap.constants import DEFAULT_MTU, MIN_MTU

log = logging.getLogger(__name__)

MAGIC = 0x54  # 'T'
# 2: the optional seen-rows block (FLAG_SEEN_ROWS); 3: the optional spread byte (FLAG_SPREAD). A message without
# the spread is still written as version 2, byte for byte what it was, so a phone on the version-2 decoder still
# reads every message of a teammate that does not send its confidence.
VERSION = 3
OLDEST_VERSION = 2

FLAG_HAS_TARGET = 0x01
FLAG_SNAPSHOT = 0x02  # the landmark block carries (part of) a periodic full snapshot
FLAG_GATE_BITS = 0x04  # a bitmap after the values says which landmarks are gates (absent: all walls)
FLAG_SEEN_ROWS = 0x08  # a block of the sender's seen-cells mask, a few rows at a time, follows the landmarks
FLAG_SPREAD = 0x10  # version 3: one byte after the pose, the sender's particle-cloud spread (its own confidence)
_KNOWN_FLAGS = FLAG_HAS_TARGET | FLAG_SNAPSHOT | FLAG_GATE_BITS | FLAG_SEEN_ROWS | FLAG_SPREAD
_KNOWN_FLAGS_V2 = _KNOWN_FLAGS & ~FLAG_SPREAD

# The spread byte: the cloud's position spread (`ParticleFilter.spread_mm`) in units of SPREAD_UNIT_MM, rounded up
# (a teammate must never read us as surer than we are) and capped at SPREAD_MAX (2 m: "not sure at all"). Values
# above SPREAD_MAX are not a spread, so the decoder rejects them.
SPREAD_UNIT_MM = 8
SPREAD_MAX = 250

# Landmark classes, as in the recency map's `kind` array.
WALL, GATE = 1, 2

MAX_ACKS = 15
ACK_WINDOW = 16  # bits in an ack mask
NO_ID = 255  # reserved: never a sender

_HEAD = struct.Struct("<BBBBHBB")  # magic, version, flags, sender, seq, rows, cols
_POSE = struct.Struct("<hhH")  # x_mm, y_mm, theta_bau
_ACK = struct.Struct("<BHH")  # peer, seq, mask
_U16 = struct.Struct("<H")

# Fixed part: head + pose + n_acks + encoding + CRC. Target, acks and landmarks come on top.
FIXED_SIZE = _HEAD.size + _POSE.size + 1 + 1 + 2
I16_MIN, I16_MAX = -32768, 32767


class Encoding(enum.IntEnum):
    NONE = 0
    GAPS = 1
    BITMAP = 2


class TeamMessageError(ProtocolError):
    """A team message that cannot be decoded; `reason` names the counter it is counted under."""

    def __init__(self, reason: str, offset: int, detail: str) -> None:
        super().__init__(f"team message rejected ({reason}) at byte {offset}: {detail}")
        self.reason = reason
        self.offset = offset


@dataclass(frozen=True)
class Ack:
    """What we heard from `peer`: its seq `seq`, and bit i of `mask` set = seq - 1 - i heard too."""

    peer: int
    seq: int
    mask: int = 0


@dataclass(frozen=True)
class TeamMessage:
    sender: int
    seq: int
    rows: int
    cols: int
    pose: tuple[int, int, int]  # x_mm, y_mm, theta_bau
    target: tuple[int, int, int] | None = None
    acks: tuple[Ack, ...] = ()
    cells: tuple[int, ...] = ()  # strictly increasing cell indices (row * cols + col)
    values: tuple[int, ...] = ()  # recency 0..255 per cell (0 = the sender no longer has a landmark there)
    snapshot: bool = False
    gates: tuple[bool, ...] = ()  # per cell: a gate (crawl under) rather than a wall; () = all walls
    seen_first_row: int = 0  # the seen-rows block: rows first..first+len(seen_rows)//cols-1 of the seen mask
    seen_rows: tuple[bool, ...] = ()  # row-major, cols bits per row; () = no block
    # The sender's cloud spread in mm, a multiple of SPREAD_UNIT_MM up to SPREAD_MAX units; None = not sent
    # (version 2). How far a teammate may trust `pose`: see ParticleFilter's teammate sightings.
    spread_mm: int | None = None


def spread_byte(spread_mm: int) -> int:
    """A spread in mm as the wire's byte: units of SPREAD_UNIT_MM rounded up, capped at SPREAD_MAX."""
    if spread_mm < 0:
        raise ValueError(f"spread {spread_mm} mm is negative")
    return min(SPREAD_MAX, -(-int(spread_mm) // SPREAD_UNIT_MM))


# Encoding ----------------------------------------------------------------------------------------------------

def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _varint_sizes(values: np.ndarray) -> np.ndarray:
    sizes = np.ones(len(values), dtype=np.int64)
    v = values.astype(np.int64) >> 7
    while np.any(v):
        sizes += v > 0
        v >>= 7
    return sizes


def _gaps(cells: np.ndarray) -> np.ndarray:
    prev = np.concatenate(([-1], cells[:-1].astype(np.int64)))
    return cells.astype(np.int64) - prev - 1


def block_sizes(cells: np.ndarray) -> tuple[int, int]:
    """(GAPS, BITMAP) byte sizes of a landmark block for sorted `cells`, count and values included."""
    n = len(cells)
    if n == 0:
        return 2, 2
    gaps = 2 + int(_varint_sizes(_gaps(cells)).sum()) + n
    first, last = int(cells[0]), int(cells[-1])
    nbytes = (last - first) // 8 + 1
    bitmap = 2 + len(_varint(first)) + len(_varint(nbytes)) + nbytes + n
    return gaps, bitmap


def header_size(n_acks: int, has_target: bool, has_spread: bool = False) -> int:
    return FIXED_SIZE + (_POSE.size if has_target else 0) + _ACK.size * n_acks + (1 if has_spread else 0)


def seen_block_size(n_rows: int, cols: int) -> int:
    return 2 + (n_rows * cols + 7) // 8 if n_rows else 0


def encoded_size(msg: TeamMessage) -> int:
    size = (header_size(len(msg.acks), msg.target is not None, msg.spread_mm is not None)
            + seen_block_size(len(msg.seen_rows) // msg.cols, msg.cols))
    if msg.cells:
        size += min(block_sizes(np.asarray(msg.cells, dtype=np.int64)))
        if any(msg.gates):
            size += (len(msg.cells) + 7) // 8
    return size


def _check_pose(name: str, pose: Sequence[int]) -> tuple[int, int, int]:
    if len(pose) != 3:
        raise ValueError(f"{name} must be (x_mm, y_mm, theta_bau), got {pose!r}")
    x, y, theta = (int(v) for v in pose)
    if not (I16_MIN <= x <= I16_MAX and I16_MIN <= y <= I16_MAX):
        raise ValueError(f"{name} ({x}, {y}) mm outside the int16 range the wire carries")
    return x, y, theta & 0xFFFF


def encode(msg: TeamMessage, mtu: int = DEFAULT_MTU) -> bytes:
    """Encode `msg`; ValueError if a field is out of range or the result would exceed `mtu`."""
    if not 0 <= msg.sender < NO_ID:
        raise ValueError(f"sender id {msg.sender} outside 0..{NO_ID - 1}")
    if not (1 <= msg.rows <= 255 and 1 <= msg.cols <= 255):
        raise ValueError(f"map {msg.rows}x{msg.cols} outside 1..255 per side")
    if len(msg.acks) > MAX_ACKS:
        raise ValueError(f"{len(msg.acks)} acks, at most {MAX_ACKS}")
    if len(msg.cells) != len(msg.values):
        raise ValueError(f"{len(msg.cells)} cells but {len(msg.values)} values")
    if msg.gates and len(msg.gates) != len(msg.cells):
        raise ValueError(f"{len(msg.cells)} cells but {len(msg.gates)} gate flags")
    with_gates = any(msg.gates)
    n_seen_rows = len(msg.seen_rows) // msg.cols
    if len(msg.seen_rows) % msg.cols or not (0 <= msg.seen_first_row and msg.seen_first_row + n_seen_rows <= msg.rows):
        raise ValueError(f"seen rows: {len(msg.seen_rows)} bits from row {msg.seen_first_row} do not fit "
                         f"{msg.rows} rows of {msg.cols}")
    if msg.spread_mm is not None and (msg.spread_mm % SPREAD_UNIT_MM
                                      or not 0 <= msg.spread_mm <= SPREAD_MAX * SPREAD_UNIT_MM):
        raise ValueError(f"spread {msg.spread_mm} mm is not a multiple of {SPREAD_UNIT_MM} up to "
                         f"{SPREAD_MAX * SPREAD_UNIT_MM} (see spread_byte)")
    ncells = msg.rows * msg.cols
    cells = np.asarray(msg.cells, dtype=np.int64)
    values = np.asarray(msg.values, dtype=np.int64)
    if len(cells):
        if cells[0] < 0 or cells[-1] >= ncells or np.any(np.diff(cells) <= 0):
            raise ValueError(f"cells must be strictly increasing within 0..{ncells - 1}")
        if values.min() < 0 or values.max() > 255:
            raise ValueError("recency values must be 0..255")
    flags = ((FLAG_HAS_TARGET if msg.target is not None else 0) | (FLAG_SNAPSHOT if msg.snapshot else 0)
             | (FLAG_GATE_BITS if with_gates else 0) | (FLAG_SEEN_ROWS if n_seen_rows else 0)
             | (FLAG_SPREAD if msg.spread_mm is not None else 0))
    version = VERSION if msg.spread_mm is not None else OLDEST_VERSION
    out = bytearray(_HEAD.pack(MAGIC, version, flags, msg.sender, msg.seq & 0xFFFF, msg.rows & 0xFF, msg.cols))
    out += _POSE.pack(*_check_pose("pose", msg.pose))
    if msg.spread_mm is not None:
        out.append(msg.spread_mm // SPREAD_UNIT_MM)
    if msg.target is not None:
        out += _POSE.pack(*_check_pose("target", msg.target))
    out.append(len(msg.acks))
    for ack in msg.acks:
        if not 0 <= ack.peer < NO_ID:
            raise ValueError(f"ack peer id {ack.peer} outside 0..{NO_ID - 1}")
        out += _ACK.pack(ack.peer, ack.seq & 0xFFFF, ack.mask & 0xFFFF)
    if len(cells) == 0:
        out.append(Encoding.NONE)
    else:
        gaps_size, bitmap_size = block_sizes(cells)
        if gaps_size <= bitmap_size:
            out.append(Encoding.GAPS)
            out += _U16.pack(len(cells))
            for gap in _gaps(cells).tolist():
                out += _varint(gap)
        else:
            out.append(Encoding.BITMAP)
            out += _U16.pack(len(cells))
            first = int(cells[0])
            rel = cells - first
            bitmap = np.zeros(int(rel[-1]) // 8 + 1, dtype=np.uint8)
            np.bitwise_or.at(bitmap, rel >> 3, (1 << (rel & 7)).astype(np.uint8))
            out += _varint(first) + _varint(len(bitmap)) + bitmap.tobytes()
        out += values.astype(np.uint8).tobytes()
        if with_gates:
            out += np.packbits(np.asarray(msg.gates, dtype=bool), bitorder="little").tobytes()
    if n_seen_rows:
        out += bytes([msg.seen_first_row, n_seen_rows])
        out += np.packbits(np.asarray(msg.seen_rows, dtype=bool), bitorder="little").tobytes()
    out += _U16.pack(crc.x25(bytes(out)))
    if len(out) > mtu:
        raise ValueError(f"team message of {len(out)} bytes exceeds the MTU of {mtu}")
    return bytes(out)


# Decoding ----------------------------------------------------------------------------------------------------

class _Reader:
    def __init__(self, data: bytes, end: int) -> None:
        self.data = data
        self.pos = 0
        self.end = end

    def take(self, n: int, what: str) -> bytes:
        if self.pos + n > self.end:
            raise TeamMessageError("truncated", self.pos, f"{what} needs {n} bytes, {self.end - self.pos} left")
        chunk = self.data[self.pos : self.pos + n]
        self.pos += n
        return chunk

    def varint(self, what: str) -> int:
        value = shift = 0
        start = self.pos
        while True:
            (byte,) = self.take(1, what)
            value |= (byte & 0x7F) << shift
            if not byte & 0x80:
                return value
            shift += 7
            if shift > 21:
                raise TeamMessageError("bad_field", start, f"{what} varint longer than 4 bytes")


def decode(
    data: bytes,
    *,
    rows: int | None = None,
    cols: int | None = None,
    bounds_mm: tuple[int, int, int, int] | None = None,
) -> TeamMessage:
    """Decode one SDU. Checks the map size against `rows`/`cols` and poses against `bounds_mm`
    (x_min, y_min, x_max, y_max) when given. Raises TeamMessageError, never anything else."""
    if len(data) < FIXED_SIZE:
        raise TeamMessageError("truncated", len(data), f"{len(data)} bytes, a message has at least {FIXED_SIZE}")
    if data[0] != MAGIC:
        raise TeamMessageError("bad_magic", 0, f"0x{data[0]:02X}, expected 0x{MAGIC:02X}")
    if not OLDEST_VERSION <= data[1] <= VERSION:
        raise TeamMessageError("bad_version", 1, f"version {data[1]}, this decoder speaks {OLDEST_VERSION}..{VERSION}")
    (fcs,) = _U16.unpack_from(data, len(data) - 2)
    if crc.x25(bytes(data[:-2])) != fcs:
        raise TeamMessageError("bad_crc", len(data) - 2, "CRC-16/X-25 mismatch")
    r = _Reader(bytes(data), len(data) - 2)
    _magic, _version, flags, sender, seq, mrows, mcols = _HEAD.unpack(r.take(_HEAD.size, "header"))
    known = _KNOWN_FLAGS if _version >= 3 else _KNOWN_FLAGS_V2
    if flags & ~known:
        raise TeamMessageError("bad_field", 2, f"unknown flag bits 0x{flags & ~known:02X} in version {_version}")
    if sender == NO_ID:
        raise TeamMessageError("bad_field", 3, f"sender id {NO_ID} is reserved")
    if mrows == 0 or mcols == 0:
        raise TeamMessageError("bad_field", 6, f"map size {mrows}x{mcols}")
    if (rows is not None and mrows != rows) or (cols is not None and mcols != cols):
        raise TeamMessageError("geometry_mismatch", 6, f"map {mrows}x{mcols}, ours is {rows}x{cols}")

    def pose(what: str) -> tuple[int, int, int]:
        at = r.pos
        x, y, theta = _POSE.unpack(r.take(_POSE.size, what))
        if bounds_mm is not None and not (bounds_mm[0] <= x <= bounds_mm[2] and bounds_mm[1] <= y <= bounds_mm[3]):
            raise TeamMessageError("bad_field", at, f"{what} ({x}, {y}) mm outside the arena {bounds_mm}")
        return x, y, theta

    own = pose("pose")
    spread = None
    if flags & FLAG_SPREAD:
        units = r.take(1, "spread")[0]
        if units > SPREAD_MAX:
            raise TeamMessageError("bad_field", r.pos - 1, f"spread byte {units}, at most {SPREAD_MAX}")
        spread = units * SPREAD_UNIT_MM
    target = pose("target") if flags & FLAG_HAS_TARGET else None
    n_acks = r.take(1, "ack count")[0]
    if n_acks > MAX_ACKS:
        raise TeamMessageError("bad_field", r.pos - 1, f"{n_acks} acks, at most {MAX_ACKS}")
    acks = []
    for _ in range(n_acks):
        at = r.pos
        peer, aseq, mask = _ACK.unpack(r.take(_ACK.size, "ack"))
        if peer == NO_ID:
            raise TeamMessageError("bad_field", at, f"ack for reserved id {NO_ID}")
        acks.append(Ack(peer, aseq, mask))
    enc_at = r.pos
    enc = r.take(1, "landmark encoding")[0]
    ncells = mrows * mcols
    cells: tuple[int, ...] = ()
    values: tuple[int, ...] = ()
    gates: tuple[bool, ...] = ()
    if enc == Encoding.NONE:
        if flags & FLAG_GATE_BITS:
            raise TeamMessageError("bad_field", 2, "gate bits flagged without landmarks")
    elif enc in (Encoding.GAPS, Encoding.BITMAP):
        (count,) = _U16.unpack(r.take(2, "landmark count"))
        if not 1 <= count <= ncells:
            raise TeamMessageError("bad_field", r.pos - 2, f"{count} landmarks in a {ncells}-cell map")
        if enc == Encoding.GAPS:
            idx = -1
            out = []
            for _ in range(count):
                at = r.pos
                idx += r.varint("landmark gap") + 1
                if idx >= ncells:
                    raise TeamMessageError("bad_field", at, f"cell index {idx} outside the {ncells}-cell map")
                out.append(idx)
            cells = tuple(out)
        else:
            at = r.pos
            first = r.varint("bitmap start")
            nbytes = r.varint("bitmap length")
            if first >= ncells or nbytes == 0 or first + 8 * (nbytes - 1) >= ncells:
                raise TeamMessageError("bad_field", at, f"bitmap of {nbytes} bytes from cell {first} leaves the map")
            bits = np.unpackbits(np.frombuffer(r.take(nbytes, "bitmap"), dtype=np.uint8), bitorder="little")
            found = np.flatnonzero(bits) + first
            if len(found) != count:
                raise TeamMessageError("bad_field", at, f"bitmap has {len(found)} cells, count says {count}")
            if len(found) and found[-1] >= ncells:
                raise TeamMessageError("bad_field", at, f"bitmap names cell {found[-1]} outside the map")
            cells = tuple(found.tolist())
        values = tuple(r.take(count, "landmark values"))
        if flags & FLAG_GATE_BITS:
            at = r.pos
            bits = np.unpackbits(np.frombuffer(r.take((count + 7) // 8, "gate bits"), np.uint8), bitorder="little")
            if bits[count:].any():
                raise TeamMessageError("bad_field", at, "gate bits set beyond the landmark count")
            gates = tuple(bool(b) for b in bits[:count])
            if not any(gates):
                raise TeamMessageError("bad_field", at, "gate bitmap present but no gate in it")
    else:
        raise TeamMessageError("bad_field", enc_at, f"unknown landmark encoding {enc}")
    seen_first, seen_rows = 0, ()
    if flags & FLAG_SEEN_ROWS:
        at = r.pos
        seen_first, n_rows = r.take(2, "seen rows header")
        if n_rows == 0 or seen_first + n_rows > mrows:
            raise TeamMessageError("bad_field", at, f"seen rows {seen_first}..{seen_first + n_rows - 1} outside "
                                                    f"the {mrows}-row map")
        nbits = n_rows * mcols
        bits = np.unpackbits(np.frombuffer(r.take((nbits + 7) // 8, "seen rows"), np.uint8), bitorder="little")
        if bits[nbits:].any():
            raise TeamMessageError("bad_field", at, "seen bits set beyond the rows")
        seen_rows = tuple(bool(b) for b in bits[:nbits])
    if r.pos != r.end:
        raise TeamMessageError("trailing_bytes", r.pos, f"{r.end - r.pos} bytes after the last block")
    return TeamMessage(sender, seq, mrows, mcols, own, target, tuple(acks), cells, values,
                       bool(flags & FLAG_SNAPSHOT), gates, seen_first, seen_rows, spread)


# Merge -------------------------------------------------------------------------------------------------------

def merge_landmarks(grid: np.ndarray, cells: Sequence[int], values: Sequence[int]) -> int:
    """The paper's recency rule, applied in place: for each received landmark (recency > 0), keep the larger
    recency if the cell already holds a landmark, else take the received one -- together, a cell-wise max.
    Received zeros (the sender lost a landmark) change nothing. Returns how many cells changed."""
    if len(cells) == 0:
        return 0
    idx = np.asarray(cells, dtype=np.int64)
    val = np.asarray(values, dtype=np.int64)
    keep = val > 0
    idx, val = idx[keep], val[keep]
    if grid.ndim != 2 or (len(idx) and (idx.min() < 0 or idx.max() >= grid.size)):
        raise ValueError(f"cell indices outside a grid of shape {grid.shape}")
    rows, cols = np.divmod(idx, grid.shape[1])
    old = grid[rows, cols].astype(np.int64)
    new = np.maximum(old, val)
    changed = new != old
    grid[rows[changed], cols[changed]] = new[changed]
    return int(changed.sum())


def _clamp_pose(pose: Sequence[int]) -> tuple[int, int, int]:
    # A wild estimate must not stop the robot from talking: clamp to what the wire carries.
    x, y, theta = (int(v) for v in pose)
    return min(max(x, I16_MIN), I16_MAX), min(max(y, I16_MIN), I16_MAX), theta & 0xFFFF


# Team node: teammates, acks, deltas ---------------------------------------------------------------------------

@dataclass
class TeamCounters:
    """Counters named after what went wrong (decode reasons) plus traffic totals."""

    sent: int = 0
    bytes_sent: int = 0
    received: int = 0
    bytes_received: int = 0
    landmarks_sent: int = 0
    landmarks_merged: int = 0
    truncated: int = 0
    bad_magic: int = 0
    bad_version: int = 0
    bad_crc: int = 0
    bad_field: int = 0
    geometry_mismatch: int = 0
    trailing_bytes: int = 0
    own_id: int = 0
    duplicate: int = 0
    expired: int = 0
    restarts: int = 0
    retracted: int = 0

    @property
    def rejected(self) -> int:
        return (self.truncated + self.bad_magic + self.bad_version + self.bad_crc + self.bad_field
                + self.geometry_mismatch + self.trailing_bytes + self.own_id)


@dataclass
class Teammate:
    """What we last heard from one other robot."""

    robot_id: int
    pose: tuple[int, int, int]
    target: tuple[int, int, int] | None
    last_heard_us: int
    messages: int = 0
    spread_mm: int | None = None  # its cloud's spread with that pose (None: it does not send one)


@dataclass
class _RxState:
    """Selective-ack state for messages we receive from one peer."""

    highest: int  # unwrapped seq
    mask: int = 0

    def see(self, seq16: int) -> str:
        """Record seq16: "new", "duplicate", or "restart" (far behind what we heard: the peer started again)."""
        d = (seq16 - self.highest) & 0xFFFF
        if d == 0:
            return "duplicate"
        if d < 0x8000:
            self.mask = ((self.mask << d) | (1 << (d - 1))) & 0xFFFF if d <= ACK_WINDOW else 0
            self.highest += d
            return "new"
        behind = 0x10000 - d
        if behind <= ACK_WINDOW:
            bit = 1 << (behind - 1)
            if self.mask & bit:
                return "duplicate"
            self.mask |= bit
            return "new"
        self.highest += -behind
        self.mask = 0
        return "restart"


@dataclass
class _PeerView:
    """Our model of what one peer holds of OUR landmarks, from its acks and from what it sent us."""

    known: np.ndarray  # uint8 per cell
    known_seq: np.ndarray  # int64 per cell: our seq that set `known` (-1 = never)
    first_seq: int = 0  # our first message after we heard of it: earlier ones were not in flight to it
    acked_highest: int = -1
    applied: set[int] = field(default_factory=set)


@dataclass
class _Sent:
    cells: np.ndarray
    values: np.ndarray


class TeamNode:
    """One phone's side of the team protocol: builds its next message, digests received ones. Push-based: bytes in,
    bytes out, time passed in; the radio pump is elsewhere. Nobody waits: a peer is whoever was heard lately."""

    def __init__(
        self,
        robot_id: int,
        rows: int,
        cols: int,
        *,
        cell_mm: int = 250,
        mtu: int = DEFAULT_MTU,
        snapshot_every: int = 16,
        min_change: int = 1,
        inflight_window: int = 4,
        expiry_us: int = 10_000_000,
        log_window: int = 32,
        follow_retractions: bool = False,
        share_min_recency: int = 1,
        seen_bytes: int = 0,
    ) -> None:
        if not 0 <= robot_id < NO_ID:
            raise ValueError(f"robot id {robot_id} outside 0..{NO_ID - 1}")
        if not (1 <= rows <= 255 and 1 <= cols <= 255):
            raise ValueError(f"map {rows}x{cols} outside 1..255 per side")
        if mtu < MIN_MTU:
            raise ValueError(f"MTU {mtu} below the L2CAP minimum {MIN_MTU}")
        self.robot_id = robot_id
        self.rows, self.cols, self.cell_mm = rows, cols, cell_mm
        self.ncells = rows * cols
        self.mtu = mtu
        self.snapshot_every = snapshot_every
        self.min_change = max(1, min_change)
        self.inflight_window = inflight_window
        self.expiry_us = expiry_us
        self.log_window = log_window
        self.follow_retractions = follow_retractions
        self.share_min_recency = share_min_recency
        # Beyond the paper: up to this many bytes per message carry rows of our seen mask (0 = off, the paper);
        # a teammate ORs them into its own, so its frontiers leave out floor we have already looked at.
        self.seen_rows_per_message = max(1, seen_bytes * 8 // cols) if seen_bytes > 0 else 0
        self._seen_cursor = 0
        margin = 4 * cell_mm
        self.bounds_mm = (-margin, -margin, cols * cell_mm + margin, rows * cell_mm + margin)
        self.counters = TeamCounters()
        self.teammates: dict[int, Teammate] = {}
        self._rx: dict[int, _RxState] = {}
        self._peers: dict[int, _PeerView] = {}
        self._seq = 0  # unwrapped seq of the next message
        self._log: dict[int, _Sent] = {}
        self._last_sent_seq = np.full(self.ncells, -(1 << 40), dtype=np.int64)
        self._last_sent_val = np.zeros(self.ncells, dtype=np.int64)
        self._pending = np.zeros(self.ncells, dtype=bool)  # snapshot cells still to send
        self._cursor = 0
        self._merged_val = np.full(self.ncells, -1, dtype=np.int64)  # value we last took from a peer
        self._merged_from = np.full(self.ncells, -1, dtype=np.int64)  # ... and from whom
        self.max_message_bytes = 0

    # -- receiving --

    def receive(
        self, data: bytes, now_us: int, grid: np.ndarray | None = None, kind: np.ndarray | None = None,
        seen: np.ndarray | None = None,
    ) -> TeamMessage | None:
        """Decode, update the teammates table and acks, merge landmarks into `grid` (in place) if given, and
        their classes (WALL/GATE) into `kind` where we take the landmark or had no class for it.
        `seen` (our seen-cells mask) takes the sender's seen rows (OR). Bad input is counted and logged, and None
        returned."""
        self.counters.bytes_received += len(data)
        try:
            msg = decode(data, rows=self.rows, cols=self.cols, bounds_mm=self.bounds_mm)
        except TeamMessageError as exc:
            setattr(self.counters, exc.reason, getattr(self.counters, exc.reason) + 1)
            log.info("%s", exc)
            return None
        if msg.sender == self.robot_id:
            self.counters.own_id += 1
            log.info("team message with our own id %d ignored", msg.sender)
            return None
        rx = self._rx.get(msg.sender)
        if rx is None:
            self._rx[msg.sender] = _RxState(msg.seq)
        else:
            state = rx.see(msg.seq)
            if state == "duplicate":
                self.counters.duplicate += 1
                return None
            if state == "restart":  # it lost what it had of ours: start its model from scratch
                self.counters.restarts += 1
                self._peers.pop(msg.sender, None)
                log.info("robot %d restarted (seq %d)", msg.sender, msg.seq)
        self.counters.received += 1
        mate = self.teammates.get(msg.sender)
        if mate is None:
            mate = self.teammates[msg.sender] = Teammate(msg.sender, msg.pose, msg.target, now_us)
            log.info("robot %d joined the team", msg.sender)
        mate.pose, mate.target, mate.last_heard_us, mate.spread_mm = msg.pose, msg.target, now_us, msg.spread_mm
        mate.messages += 1
        peer = self._peers.setdefault(msg.sender, self._new_peer())
        for ack in msg.acks:
            if ack.peer == self.robot_id:
                self._apply_ack(peer, ack)
        if msg.cells:
            cells = np.asarray(msg.cells, dtype=np.int64)
            values = np.asarray(msg.values, dtype=np.uint8)
            # The sender obviously holds what it just told us: no need to send it back unchanged.
            peer.known[cells] = values
            peer.known_seq[cells] = self._seq - 1
            if grid is not None:
                taken = self._merge(grid, msg.sender, cells, values.astype(np.int64))
                if kind is not None:
                    self._merge_kind(grid, kind, cells, values, msg.gates, taken)
        if seen is not None and msg.seen_rows:
            n_rows = len(msg.seen_rows) // self.cols
            block = np.asarray(msg.seen_rows, dtype=bool).reshape(n_rows, self.cols)
            rows = seen[msg.seen_first_row:msg.seen_first_row + n_rows]
            rows[block] = True if seen.dtype == bool else 1
        return msg

    @staticmethod
    def _merge_kind(grid: np.ndarray, kind: np.ndarray, cells: np.ndarray, values: np.ndarray,
                    gates: tuple[bool, ...], taken: np.ndarray) -> None:
        received = np.where(np.asarray(gates, dtype=bool), GATE, WALL) if gates else np.full(len(cells), WALL)
        flat_kind = kind.reshape(-1) if kind.flags.c_contiguous else kind.flat
        flat_grid = grid.reshape(-1) if grid.flags.c_contiguous else grid.flat
        unknown = (flat_grid[cells] > 0) & (flat_kind[cells] == 0) & (values > 0)
        update = taken | unknown
        flat_kind[cells[update]] = received[update]

    def _merge(self, grid: np.ndarray, sender: int, cells: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Merge into `grid`; returns the mask (over `cells`) of landmarks taken from the sender."""
        if grid.shape != (self.rows, self.cols):
            raise ValueError(f"grid of shape {grid.shape}, the team map is {self.rows}x{self.cols}")
        flat = grid.reshape(-1) if grid.flags.c_contiguous else grid.flat  # a view either way: writes land in grid
        if self.follow_retractions:
            # Cells we hold only because this sender told us, untouched by our own camera since: follow its value
            # down (decay, or 0 = it no longer believes in the landmark) instead of keeping the old maximum.
            # "Untouched" allows our own empty rays to have worn it down: that is evidence against it, not for it.
            held = flat[cells].astype(np.int64)
            mine = (self._merged_from[cells] == sender) & (held <= self._merged_val[cells]) & (held > 0)
            lower = mine & (values < self._merged_val[cells])
            if np.any(lower):
                idx = cells[lower]
                new = np.minimum(values[lower], held[lower])
                flat[idx] = new
                self._merged_val[idx] = new
                gone = idx[new == 0]
                self._merged_from[gone] = -1
                self.counters.retracted += len(gone)
        old = flat[cells].astype(np.int64)
        raise_ = (values > 0) & (values > old)
        idx = cells[raise_]
        flat[idx] = values[raise_]
        self._merged_val[idx] = values[raise_]
        self._merged_from[idx] = sender
        self.counters.landmarks_merged += len(idx)
        return raise_

    def _new_peer(self) -> _PeerView:
        return _PeerView(np.zeros(self.ncells, dtype=np.uint8), np.full(self.ncells, -1, dtype=np.int64),
                         first_seq=self._seq)

    def _apply_ack(self, peer: _PeerView, ack: Ack) -> None:
        last = self._seq - 1
        if last < 0:
            return
        full = last - ((last - ack.seq) & 0xFFFF)
        seqs = [full] + [full - 1 - i for i in range(ACK_WINDOW) if ack.mask >> i & 1]
        peer.acked_highest = max(peer.acked_highest, full)
        for s in sorted(seqs):
            sent = self._log.get(s)
            if sent is None or s in peer.applied:
                continue
            peer.applied.add(s)
            newer = peer.known_seq[sent.cells] < s
            peer.known[sent.cells[newer]] = sent.values[newer]
            peer.known_seq[sent.cells[newer]] = s
        floor = self._seq - self.log_window
        peer.applied = {s for s in peer.applied if s >= floor}

    def expire(self, now_us: int) -> list[int]:
        """Forget robots not heard for `expiry_us` (they left, or their link died). Returns their ids."""
        gone = [rid for rid, mate in self.teammates.items() if now_us - mate.last_heard_us > self.expiry_us]
        for rid in gone:
            del self.teammates[rid]
            self._peers.pop(rid, None)
            self._rx.pop(rid, None)
            self.counters.expired += 1
            log.info("robot %d left the team (silent for more than %d us)", rid, self.expiry_us)
        return gone

    def live_teammates(self, now_us: int) -> list[Teammate]:
        """The robots heard within `expiry_us`, in id order. Expires the silent
        ones first, so a robot that left stops steering our frontier choice even if we have nothing to send."""
        self.expire(now_us)
        return [self.teammates[rid] for rid in sorted(self.teammates)]

    def nearest(self, x_mm: int, y_mm: int) -> Teammate | None:
        """The nearest other robot (the paper tracks exactly this one); ties go to the lower id."""
        best = None
        best_d2 = 0
        for rid in sorted(self.teammates):
            mate = self.teammates[rid]
            d2 = (mate.pose[0] - x_mm) ** 2 + (mate.pose[1] - y_mm) ** 2
            if best is None or d2 < best_d2:
                best, best_d2 = mate, d2
        return best

    # -- sending --

    def _differs(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = a.astype(np.int64)
        b = b.astype(np.int64)
        return (a != b) & (((a > 0) != (b > 0)) | (np.abs(a - b) >= self.min_change))

    def make_message(
        self,
        grid: np.ndarray,
        pose: Sequence[int],
        target: Sequence[int] | None = None,
        now_us: int | None = None,
        mtu: int | None = None,
        kind: np.ndarray | None = None,
        seen: np.ndarray | None = None,
        spread_mm: int | None = None,
    ) -> bytes:
        """Our next message: pose, target, acks, and the landmark changes our peers lack, most important first,
        as many as fit in the MTU (`mtu` overrides the node's, e.g. the smallest a peer negotiated). Never exceeds
        it. `now_us` (if given) expires silent peers first; `kind` (the map's WALL/GATE array) adds gate bits;
        `seen` (our seen-cells mask) adds the next rows of it, in turn, if the node has `seen_bytes`; `spread_mm`
        (our cloud's spread) goes with the pose as one byte, so a teammate that sees us knows how far to trust it."""
        mtu = self.mtu if mtu is None else mtu
        if mtu < MIN_MTU:
            raise ValueError(f"MTU {mtu} below the L2CAP minimum {MIN_MTU}")
        if grid.shape != (self.rows, self.cols):
            raise ValueError(f"grid of shape {grid.shape}, the team map is {self.rows}x{self.cols}")
        if now_us is not None:
            self.expire(now_us)
        seq = self._seq
        current = grid.reshape(-1).astype(np.int64)
        if self.share_min_recency > 1:  # unconfirmed landmarks stay home (sent as "none here")
            current = np.where(current >= self.share_min_recency, current, 0)
        if kind is not None and kind.shape != grid.shape:
            raise ValueError(f"kind of shape {kind.shape}, the grid is {grid.shape}")
        gate_flat = None if kind is None else (kind.reshape(-1) == GATE)
        if self.snapshot_every and seq % self.snapshot_every == 0:
            self._pending |= current > 0
        acks = []
        for rid in sorted(self._rx):
            rx = self._rx[rid]
            acks.append(Ack(rid, rx.highest & 0xFFFF, rx.mask))
        has_target = target is not None
        spread = None if spread_mm is None else spread_byte(spread_mm) * SPREAD_UNIT_MM
        has_spread = spread is not None
        base = header_size(0, has_target, has_spread)
        max_acks = max(0, min(MAX_ACKS, (mtu - base) // _ACK.size))
        acks = acks[:max_acks]
        n_seen = 0
        if seen is not None and self.seen_rows_per_message:
            if seen.shape != grid.shape:
                raise ValueError(f"seen of shape {seen.shape}, the grid is {grid.shape}")
            n_seen = min(self.seen_rows_per_message, self.rows - self._seen_cursor)
            if header_size(len(acks), has_target, has_spread) + seen_block_size(n_seen, self.cols) > mtu:
                n_seen = 0
        seen_first = self._seen_cursor
        budget = mtu - header_size(len(acks), has_target, has_spread) - seen_block_size(n_seen, self.cols)

        wanted = self._pending.copy()
        urgent = self._pending & (current > 0)
        if self._peers:
            for peer in self._peers.values():
                lacks = self._differs(current, peer.known)
                inflight = ((self._last_sent_seq > peer.acked_highest) & (self._last_sent_seq >= peer.first_seq)
                            & (seq - self._last_sent_seq <= self.inflight_window)
                            & ~self._differs(current, self._last_sent_val))
                lacks &= ~inflight
                wanted |= lacks
                urgent |= lacks & ((current > 0) != (peer.known > 0))
        else:
            changed = self._differs(current, self._last_sent_val)
            wanted |= changed
            urgent |= changed & ((current > 0) != (self._last_sent_val > 0))
        candidates = np.flatnonzero(wanted)
        chosen = candidates
        if len(candidates):
            order = (candidates - self._cursor) % self.ncells + np.where(urgent[candidates], 0, self.ncells)
            ranked = candidates[np.argsort(order, kind="stable")]
            is_gate = gate_flat[ranked] if gate_flat is not None else np.zeros(len(ranked), dtype=bool)
            gates_before = np.cumsum(is_gate)
            lo, hi = 0, len(ranked)  # largest k whose block fits
            while lo < hi:
                mid = (lo + hi + 1) // 2
                gate_bytes = (mid + 7) // 8 if gates_before[mid - 1] else 0
                if min(block_sizes(np.sort(ranked[:mid]))) + gate_bytes <= budget:
                    lo = mid
                else:
                    hi = mid - 1
            chosen = np.sort(ranked[:lo])
            if lo < len(ranked):
                self._cursor = (int(ranked[lo - 1]) + 1) % self.ncells if lo else self._cursor
        values = current[chosen]
        gate_flags = gate_flat[chosen] if gate_flat is not None and len(chosen) else np.zeros(0, dtype=bool)
        snapshot = bool(np.any(self._pending[chosen])) if len(chosen) else False
        msg = TeamMessage(
            self.robot_id, seq & 0xFFFF, self.rows, self.cols, _clamp_pose(pose),
            None if target is None else _clamp_pose(target), tuple(acks),
            tuple(chosen.tolist()), tuple(values.tolist()), snapshot,
            tuple(bool(g) for g in gate_flags) if gate_flags.any() else (),
            seen_first if n_seen else 0,
            tuple(bool(b) for b in np.asarray(seen[seen_first:seen_first + n_seen]).reshape(-1)) if n_seen else (),
            spread,
        )
        data = encode(msg, mtu)
        if n_seen:
            self._seen_cursor = (seen_first + n_seen) % self.rows
        self._pending[chosen] = False
        self._last_sent_seq[chosen] = seq
        self._last_sent_val[chosen] = values
        self._log[seq] = _Sent(chosen.astype(np.int64), values.astype(np.uint8))
        self._log.pop(seq - self.log_window, None)
        self._seq += 1
        self.counters.sent += 1
        self.counters.bytes_sent += len(data)
        self.counters.landmarks_sent += len(chosen)
        self.max_message_bytes = max(self.max_message_bytes, len(data))
        return data
