"""An IrLAP subset: discovery, connection set-up with negotiation, normal response mode, and disconnection.

The phone is the primary and the MCP2150 the secondary (the chip can be nothing else). Both stations are push-based
engines: `feed(frame, now_us)` takes one received frame (a SIR payload: address, control, information) and
`tick(now_us)` runs the timers; both return the frames to transmit now. Time is passed in, never read, so a run in
virtual time repeats exactly.

What is emulated, after IrLAP 1.1 (IrDA, 1996), cited by section:
- frame formats (§5.2): address byte = 7-bit connection address + C/R bit; I, S and U control bytes with the P/F bit;
- single-slot XID discovery (§6.3) with 32-bit device addresses and a nickname in the discovery information;
- SNRM/UA negotiation (§6.6) of baud rate, max and min turnaround, data size, window size, extra BOFs and the
  link-disconnect time; both sides then use the negotiated values;
- normal response mode (§6.7): the primary polls with P, the secondary answers with F; the F-timer re-polls when an
  answer is lost; Ns/Nr modulo 8 with a window of up to 7; REJ and go-back-N from Nr; RNR when the receiver is busy;
- link disconnection after the negotiated link-disconnect time without hearing the peer (§6.11), and DISC/UA (§6.10).
Left out: multi-slot discovery, SREJ, FRMR recovery (a FRMR drops the link), the 3-second "threshold" warning,
IrLMP/TinyTP/IrCOMM headers (the I-frame information field carries the UART bytes directly).
"""

from __future__ import annotations

import enum
import logging
import struct
from dataclasses import dataclass

from bridge.errors import FrameError
from bridge.irda.sir import DEFAULT_XBOFS
from bridge.uart import wire_time_us

log = logging.getLogger(__name__)

# --- spec constants -------------------------------------------------------------------------------------------------

CR_BIT = 0x01  # in the address byte: 1 = command (§5.2.1)
BROADCAST_CONN = 0x7F  # connection address before one is assigned (address byte 0xFE / 0xFF)
BROADCAST_DEVICE = 0xFFFFFFFF
PF = 0x10  # poll/final bit of the control byte (§5.2.2)
MOD = 8  # sequence numbers are modulo 8 (§5.2.2.1), so a window holds at most 7 frames


class SType(enum.IntEnum):  # supervisory frames (§5.2.2.2), Nr in bits 5-7
    RR = 0x01
    RNR = 0x05
    REJ = 0x09
    SREJ = 0x0D


class UType(enum.IntEnum):  # unnumbered frames (§5.2.2.3), P/F bit cleared
    UI = 0x03
    DM = 0x0F
    XID_CMD = 0x2F
    DISC = 0x43
    UA = 0x63
    SNRM = 0x83
    FRMR = 0x87
    XID_RSP = 0xAF
    TEST = 0xE3


XID_FORMAT = 0x01  # discovery XID format identifier (§6.3.2)
XID_FINAL_SLOT = 0xFF
XID_VERSION = 0x00
CHARSET_ASCII = 0x00
MAX_NICKNAME = 22  # bytes of nickname in the discovery information

# negotiation parameters (§6.6): PI, then bit i of the PV means VALUES[i]
PI_BAUD = 0x01
PI_MAX_TURNAROUND = 0x82
PI_DATA_SIZE = 0x83
PI_WINDOW = 0x84
PI_XBOFS = 0x85
PI_MIN_TURNAROUND = 0x86
PI_LINK_DISCONNECT = 0x08

BAUDS = (2400, 9600, 19200, 38400, 57600, 115200, 576000, 1152000, 4000000)
MAX_TURNAROUND_MS = (500, 250, 100, 50, 25, 10, 5)
DATA_SIZES = (64, 128, 256, 512, 1024, 2048)
WINDOWS = (1, 2, 3, 4, 5, 6, 7)
XBOFS_AT_115200 = (48, 24, 12, 5, 3, 2, 1, 0)  # scaled down by baud / 115200 at lower speeds
MIN_TURNAROUND_US = (10_000, 5_000, 1_000, 500, 100, 50, 10, 0)
LINK_DISCONNECT_S = (3, 8, 12, 16, 20, 25, 30, 40)
DISCOVERY_BAUD = 9600  # discovery and set-up always run at 9600 baud (§6.3)

US_PER_S = 1_000_000




# --- frames ---------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)  # slots: built for every packet on the wire
class Frame:
    conn: int  # 7-bit connection address
    command: bool
    control: int
    info: bytes = b""

    @property
    def kind(self) -> str:
        if not self.control & 0x01:
            return "I"
        return "S" if self.control & 0x03 == 0x01 else "U"

    @property
    def pf(self) -> bool:
        return bool(self.control & PF)

    @property
    def ns(self) -> int:
        return (self.control >> 1) & 0x07

    @property
    def nr(self) -> int:
        return self.control >> 5

    @property
    def stype(self) -> int:
        return self.control & 0x0F

    @property
    def utype(self) -> int:
        return self.control & ~PF & 0xFF

    def encode(self) -> bytes:
        return bytes([(self.conn << 1) | (CR_BIT if self.command else 0), self.control]) + self.info


def parse_frame(raw: bytes) -> Frame:
    if len(raw) < 2:
        raise FrameError(f"frame of {len(raw)} bytes has no address and control byte")
    if len(raw) == 2:  # a supervisory or bare unnumbered frame: a few kinds, over and over; a Frame is immutable
        key = raw if type(raw) is bytes else bytes(raw)
        frame = _bare_frames.get(key)
        if frame is None:
            frame = _bare_frames[key] = Frame(raw[0] >> 1, bool(raw[0] & CR_BIT), raw[1], b"")
        return frame
    return Frame(raw[0] >> 1, bool(raw[0] & CR_BIT), raw[1], bytes(raw[2:]))


_bare_frames: dict[bytes, Frame] = {}  # at most 65,536 two-byte frames


def i_frame(conn: int, command: bool, ns: int, nr: int, pf: bool, info: bytes) -> Frame:
    return Frame(conn, command, ((nr % MOD) << 5) | (PF if pf else 0) | ((ns % MOD) << 1), info)


def s_frame(conn: int, command: bool, stype: SType, nr: int, pf: bool) -> Frame:
    control = ((nr % MOD) << 5) | (PF if pf else 0) | int(stype)
    key = (conn, command, control)  # every poll and idle answer is one: 128 x 2 x 256 possible, a few used
    frame = _s_frames.get(key)
    if frame is None:
        frame = _s_frames[key] = Frame(conn, command, control)
    return frame


_s_frames: dict[tuple[int, bool, int], Frame] = {}


def s_frame_bytes(conn: int, command: bool, stype: SType, nr: int) -> bytes:
    """`s_frame(conn, command, stype, nr, True).encode()`, built once per frame (a poll or an idle answer)."""
    key = (conn, command, ((nr % MOD) << 5) | PF | int(stype))
    data = _s_frame_bytes.get(key)
    if data is None:
        data = _s_frame_bytes[key] = s_frame(conn, command, stype, nr, True).encode()
    return data


_s_frame_bytes: dict[tuple[int, bool, int], bytes] = {}  # as many as `_s_frames`


def u_frame(conn: int, command: bool, utype: UType, pf: bool, info: bytes = b"") -> Frame:
    return Frame(conn, command, int(utype) | (PF if pf else 0), info)


# --- quality of service (negotiation) -------------------------------------------------------------------------------


def _mask_upto(values: tuple[int, ...], limit: int) -> int:
    """Bits for every value <= limit: 'I can receive this size and anything smaller'."""
    return sum(1 << i for i, v in enumerate(values) if v <= limit)


def _bit_of(values: tuple[int, ...], value: int) -> int:
    if value not in values:
        raise ValueError(f"{value} is not one of {values}")
    return 1 << values.index(value)


def _highest(values: tuple[int, ...], mask: int) -> int | None:
    best = None
    for i, v in enumerate(values):
        if mask >> i & 1:
            best = v
    return best


def _best_of(values: tuple[int, ...], mask: int) -> int | None:
    """The value of the highest set bit (the bit order, not the numeric order, ranks these tables)."""
    for i in range(len(values) - 1, -1, -1):
        if mask >> i & 1:
            return values[i]
    return None


@dataclass(frozen=True)
class Qos:
    """One station's parameter list, each field the bit mask sent on the wire."""

    baud: int = _mask_upto(BAUDS, 115200) & ~1  # 9600..115200
    max_turnaround: int = _bit_of(MAX_TURNAROUND_MS, 500)
    data_size: int = _mask_upto(DATA_SIZES, 2048)
    window: int = _mask_upto(WINDOWS, 7)
    xbofs: int = _bit_of(XBOFS_AT_115200, 12)
    min_turnaround: int = _bit_of(MIN_TURNAROUND_US, 1000)
    link_disconnect: int = _mask_upto(LINK_DISCONNECT_S, 3)

    @classmethod
    def station(cls, *, bauds: tuple[int, ...] = (9600, 19200, 38400, 57600, 115200), max_turnaround_ms: int = 500,
                data_size: int = 2048, window: int = 7, xbofs: int = 12, min_turnaround_us: int = 1000,
                link_disconnect_s: int = 3) -> Qos:
        """A parameter list from plain values: receive limits (data size, window) include every smaller value."""
        return cls(
            baud=sum(_bit_of(BAUDS, b) for b in bauds),
            max_turnaround=_bit_of(MAX_TURNAROUND_MS, max_turnaround_ms),
            data_size=_bit_of(DATA_SIZES, data_size) | _mask_upto(DATA_SIZES, data_size),
            window=_bit_of(WINDOWS, window) | _mask_upto(WINDOWS, window),
            xbofs=_bit_of(XBOFS_AT_115200, xbofs),
            min_turnaround=_bit_of(MIN_TURNAROUND_US, min_turnaround_us),
            link_disconnect=_bit_of(LINK_DISCONNECT_S, link_disconnect_s)
            | _mask_upto(LINK_DISCONNECT_S, link_disconnect_s),
        )

    def encode(self) -> bytes:
        return (bytes([PI_BAUD, 2]) + struct.pack("<H", self.baud)
                + bytes([PI_MAX_TURNAROUND, 1, self.max_turnaround, PI_DATA_SIZE, 1, self.data_size,
                         PI_WINDOW, 1, self.window, PI_XBOFS, 1, self.xbofs,
                         PI_MIN_TURNAROUND, 1, self.min_turnaround, PI_LINK_DISCONNECT, 1, self.link_disconnect]))

    @classmethod
    def decode(cls, data: bytes) -> Qos:
        """Parse a PI/PL/PV list; absent parameters keep the spec defaults, unknown PIs are skipped (§6.6.1)."""
        values: dict[int, int] = {}
        i = 0
        while i < len(data):
            if i + 2 > len(data):
                raise FrameError(f"parameter list truncated at byte {i} of {len(data)}")
            pi, pl = data[i], data[i + 1]
            if pl == 0 or i + 2 + pl > len(data):
                raise FrameError(f"parameter 0x{pi:02X} at byte {i}: length {pl} does not fit in {len(data)} bytes")
            values[pi] = int.from_bytes(data[i + 2 : i + 2 + pl], "little")
            i += 2 + pl
        base = cls.station(bauds=(9600,), link_disconnect_s=3, data_size=64, window=1, max_turnaround_ms=500,
                           xbofs=12, min_turnaround_us=10_000)
        return cls(
            baud=values.get(PI_BAUD, base.baud),
            max_turnaround=values.get(PI_MAX_TURNAROUND, base.max_turnaround),
            data_size=values.get(PI_DATA_SIZE, base.data_size),
            window=values.get(PI_WINDOW, base.window),
            xbofs=values.get(PI_XBOFS, base.xbofs),
            min_turnaround=values.get(PI_MIN_TURNAROUND, base.min_turnaround),
            link_disconnect=values.get(PI_LINK_DISCONNECT, base.link_disconnect),
        )


@dataclass(frozen=True)
class LinkParams:
    """What a station uses once connected: type 0 values are common, type 1 values are the peer's (§6.6.2)."""

    baud: int
    link_disconnect_us: int
    tx_data_size: int  # largest information field the peer accepts
    tx_window: int  # frames the peer accepts before it must answer
    tx_xbofs: int  # extra BOFs the peer asks for, at this baud
    peer_max_turnaround_us: int  # longest the peer may keep the line
    peer_min_turnaround_us: int  # pause the peer needs after it transmitted, before we may send


def negotiate(local: Qos, remote: Qos) -> LinkParams:
    baud = _highest(BAUDS, local.baud & remote.baud)
    ldt = _highest(LINK_DISCONNECT_S, local.link_disconnect & remote.link_disconnect)
    if baud is None:
        raise FrameError(f"no common baud rate (local 0x{local.baud:X}, peer 0x{remote.baud:X})")
    if ldt is None:
        raise FrameError(f"no common link-disconnect time (local 0x{local.link_disconnect:X}, "
                         f"peer 0x{remote.link_disconnect:X})")
    size = _highest(DATA_SIZES, remote.data_size) or 64
    window = _highest(WINDOWS, remote.window) or 1
    xbofs = _best_of(XBOFS_AT_115200, remote.xbofs)
    max_ta = _best_of(MAX_TURNAROUND_MS, remote.max_turnaround)
    min_ta = _best_of(MIN_TURNAROUND_US, remote.min_turnaround)
    return LinkParams(
        baud=baud,
        link_disconnect_us=ldt * US_PER_S,
        tx_data_size=size,
        tx_window=window,
        tx_xbofs=(DEFAULT_XBOFS if xbofs is None else xbofs * baud // 115200),
        peer_max_turnaround_us=(500 if max_ta is None else max_ta) * 1000,
        peer_min_turnaround_us=10_000 if min_ta is None else min_ta,
    )


def frame_time_us(n_bytes: int, baud: int) -> int:
    """Time to send n bytes of a frame on the SIR line."""
    return wire_time_us(n_bytes, baud)


# --- discovery and connection information fields ---------------------------------------------------------------------


@dataclass(frozen=True)
class Xid:
    source: int
    dest: int
    flags: int = 0x00  # slot count code 0 = one slot
    slot: int = 0
    version: int = XID_VERSION
    discovery: bytes = b""  # hints + charset + nickname (responses and the final slot only)

    def encode(self) -> bytes:
        return struct.pack("<BIIBBB", XID_FORMAT, self.source, self.dest, self.flags, self.slot,
                           self.version) + self.discovery

    @classmethod
    def decode(cls, info: bytes) -> Xid:
        if len(info) < 12:
            raise FrameError(f"XID information of {len(info)} bytes is shorter than 12")
        fmt, source, dest, flags, slot, version = struct.unpack_from("<BIIBBB", info)
        if fmt != XID_FORMAT:
            raise FrameError(f"XID format identifier 0x{fmt:02X} is not discovery (0x01)")
        return cls(source, dest, flags, slot, version, bytes(info[12:]))


def discovery_info(hints: bytes, nickname: str) -> bytes:
    name = nickname.encode("ascii", "replace")[:MAX_NICKNAME]
    return bytes(hints) + bytes([CHARSET_ASCII]) + name


def nickname_of(discovery: bytes) -> str:
    """The nickname after the hint bytes (each with bit 7 = 'another hint byte follows') and the charset."""
    i = 0
    while i < len(discovery) and discovery[i] & 0x80:
        i += 1
    i += 2  # last hint byte, charset
    return discovery[i:].decode("ascii", "replace") if i <= len(discovery) else ""


@dataclass(frozen=True)
class Connect:
    """SNRM and UA information: device addresses, the new connection address (SNRM only), parameters."""

    source: int
    dest: int
    conn: int | None
    qos: Qos

    def encode(self) -> bytes:
        head = struct.pack("<II", self.source, self.dest)
        if self.conn is not None:
            head += bytes([self.conn << 1])
        return head + self.qos.encode()

    @classmethod
    def decode(cls, info: bytes, with_conn: bool) -> Connect:
        need = 9 if with_conn else 8
        if len(info) < need:
            raise FrameError(f"{'SNRM' if with_conn else 'UA'} information of {len(info)} bytes, need {need}")
        source, dest = struct.unpack_from("<II", info)
        conn = info[8] >> 1 if with_conn else None
        if conn is not None and conn in (0, BROADCAST_CONN):
            raise FrameError(f"SNRM assigns reserved connection address 0x{conn:02X}")
        return cls(source, dest, conn, Qos.decode(bytes(info[need:])))


# --- shared station machinery -----------------------------------------------------------------------------------------


@dataclass
class IrlapCounters:
    tx_frames: int = 0
    rx_frames: int = 0
    tx_i_frames: int = 0
    rx_i_frames: int = 0
    bytes_sent: int = 0  # application bytes acknowledged by the peer
    bytes_delivered: int = 0  # application bytes handed up, in order, exactly once
    retransmissions: int = 0  # I-frames sent again (go-back-N)
    rx_sequence_errors: int = 0  # I-frames with an unexpected Ns (lost predecessor or duplicate), not delivered
    rej_sent: int = 0
    rej_received: int = 0
    rnr_sent: int = 0
    rnr_received: int = 0
    invalid_nr: int = 0  # Nr outside the frames in flight: frame ignored
    f_timer_expiries: int = 0  # primary: a poll got no final answer in time
    malformed: int = 0  # frames too short or with undecodable information
    ignored: int = 0  # frames for another connection, or not expected in the current state
    discoveries: int = 0
    discovery_timeouts: int = 0
    setup_timeouts: int = 0
    negotiation_failures: int = 0
    connects: int = 0
    link_lost: int = 0  # link-disconnect time elapsed without hearing the peer
    disconnects: int = 0  # orderly DISC/UA, or DM
    bytes_discarded: int = 0  # queued or unacknowledged bytes thrown away when the link went down


@dataclass(frozen=True)
class LinkEvent:
    t_us: int
    kind: str  # "up" | "down"
    reason: str
    peer: int | None = None  # the peer's 32-bit device address


class _Window:
    """The I-frames in flight: frames[0] carries Ns = va; the first `sent` are on the wire since the last go-back."""

    def __init__(self) -> None:
        self.va = 0
        self.frames: list[bytes] = []
        self.sent = 0
        self.high = 0  # how many of `frames` have been transmitted at least once

    @property
    def vs(self) -> int:
        return (self.va + self.sent) % MOD

    def ack(self, nr: int) -> int | None:
        """Drop frames the peer has acknowledged; None when Nr acknowledges something never sent."""
        k = (nr - self.va) % MOD
        if not k:  # nothing newly acknowledged (every idle poll and answer): what the general lines leave
            self.va = nr % MOD
            return 0
        if k > self.high:
            return None
        acked = sum(len(f) for f in self.frames[:k])
        del self.frames[:k]
        self.va = nr % MOD
        self.sent = max(0, self.sent - k)
        self.high -= k
        return acked

    def go_back(self) -> None:
        self.sent = 0

    def clear(self) -> int:
        dropped = sum(len(f) for f in self.frames)
        self.frames.clear()
        self.sent = self.high = 0
        self.va = 0
        return dropped


class _Station:
    """State shared by both ends: identity, data queues, the I-frame window, counters and events."""

    role = "station"

    def __init__(self, address: int, nickname: str, qos: Qos, hints: bytes) -> None:
        if not 0 < address < BROADCAST_DEVICE:
            raise ValueError(f"device address must be 1..0xFFFFFFFE, got 0x{address:X}")
        self.address = address
        self.nickname = nickname
        self.qos = qos
        self.hints = hints
        self.counters = IrlapCounters()
        self.events: list[LinkEvent] = []
        self.params: LinkParams | None = None
        self.peer: int | None = None
        self.peer_nickname = ""
        self.conn = BROADCAST_CONN
        self.vr = 0
        self.window = _Window()
        self.pending = bytearray()  # application bytes not yet in an I-frame
        self.received = bytearray()  # application bytes delivered, waiting for the owner
        self.rx_limit = 1 << 20  # receive buffer: beyond this we answer RNR
        self.tx_data_cap = 2048  # our own limits on what we send, whatever the peer accepts
        self.tx_window_cap = 7
        self.now = 0
        self.last_heard_us = 0
        self.seq_error = False  # an I-frame was missed since our last answer: say REJ
        self.peer_busy = False
        self._out: list[bytes] = []

    # application side ------------------------------------------------------------------------------------------------

    def send(self, data: bytes) -> None:
        self.pending += data

    def recv(self) -> bytes:
        if not self.received:  # asked every tick, mostly with nothing there: what the copy of nothing gives
            return b""
        out = bytes(self.received)
        self.received.clear()
        return out

    def pop_events(self) -> list[LinkEvent]:
        out, self.events = self.events, []
        return out

    @property
    def connected(self) -> bool:
        return self.params is not None

    @property
    def busy_receiving(self) -> bool:
        return len(self.received) >= self.rx_limit

    @property
    def xbofs(self) -> int:
        """Extra BOFs to put before each frame we send (what the peer asked for once connected)."""
        return self.params.tx_xbofs if self.params is not None else DEFAULT_XBOFS

    @property
    def baud(self) -> int:
        return self.params.baud if self.params is not None else DISCOVERY_BAUD

    # frame plumbing --------------------------------------------------------------------------------------------------

    def _emit(self, frame: Frame) -> None:
        self.counters.tx_frames += 1
        if not frame.control & 0x01:  # `frame.kind == "I"`
            self.counters.tx_i_frames += 1
        self._out.append(frame.encode())

    def _emit_supervisory(self, command: bool, stype: SType, nr: int) -> None:
        """`_emit(s_frame(self.conn, command, stype, nr, True))`: a supervisory frame is never an I-frame, and its
        bytes are built once (`s_frame_bytes`)."""
        self.counters.tx_frames += 1
        self._out.append(s_frame_bytes(self.conn, command, stype, nr))

    # Both stations are tables of per-state handlers (`_rx_handlers`, `_tick_handlers`, set by each subclass).
    def feed(self, raw: bytes, now_us: int) -> list[bytes]:
        """One received frame (SIR payload); returns the frames to send now."""
        self.now = now_us
        frame = self._parse(raw)
        if frame is not None:
            self._rx_handlers[self.state](self, frame)
        return self.tick(now_us)

    def tick(self, now_us: int) -> list[bytes]:
        """Run the current state's timers; returns the frames to send now."""
        self.now = now_us
        self._tick_handlers[self.state](self)
        out, self._out = self._out, []  # `_flush`, written out: every station runs this every tick
        return out

    def _flush(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    def _parse(self, raw: bytes) -> Frame | None:
        try:
            frame = parse_frame(raw)
        except FrameError as exc:
            self.counters.malformed += 1
            log.debug("%s: %s", self.role, exc)
            return None
        self.counters.rx_frames += 1
        return frame

    def _take_ack(self, frame: Frame) -> bool:
        acked = self.window.ack(frame.control >> 5)  # `frame.nr`
        if acked is None:
            self.counters.invalid_nr += 1
            log.debug("%s: Nr %d outside va=%d..vs=%d", self.role, frame.nr, self.window.va, self.window.vs)
            return False
        self.counters.bytes_sent += acked
        return True

    def _take_data(self, frame: Frame) -> None:
        """An I-frame from the peer: deliver it only when it is the next in sequence (exactly once, in order)."""
        self.counters.rx_i_frames += 1
        if frame.ns != self.vr:
            self.counters.rx_sequence_errors += 1
            self.seq_error = True
            return
        if self.busy_receiving:
            return  # not acknowledged: the peer resends after our RNR clears
        self.received += frame.info
        self.counters.bytes_delivered += len(frame.info)
        self.vr = (self.vr + 1) % MOD

    def _take_supervisory(self, frame: Frame) -> None:
        stype = frame.control & 0x0F  # `frame.stype`
        if stype == SType.REJ:
            self.counters.rej_received += 1
        self.peer_busy = stype == SType.RNR
        if self.peer_busy:
            self.counters.rnr_received += 1

    def _burst(self, command: bool) -> None:
        """Our turn on the line: unsent window frames (new data first filling the window), the last one with P/F;
        with nothing to send, a supervisory frame with P/F carrying our Nr."""
        params = self.params
        assert params is not None
        w = self.window
        size, cap = params.tx_data_size, self.tx_data_cap  # min() of each pair, as comparisons
        if cap < size:
            size = cap
        window, cap = params.tx_window, self.tx_window_cap
        if cap < window:
            window = cap
        if not self.peer_busy:
            while len(w.frames) < window and self.pending:
                chunk = bytes(self.pending[:size])
                del self.pending[:size]
                w.frames.append(chunk)
        todo = [] if self.peer_busy else list(range(w.sent, len(w.frames)))
        for i in todo:
            if i < w.high:
                self.counters.retransmissions += 1
            last = i == todo[-1]
            self._emit(i_frame(self.conn, command, (w.va + i) % MOD, self.vr, last, w.frames[i]))
        if todo:
            w.sent = len(w.frames)
            w.high = max(w.high, w.sent)
        else:
            self._emit_supervisory(command, self._supervisory(), self.vr)
        self.seq_error = False

    def _supervisory(self) -> SType:
        if self.busy_receiving:
            self.counters.rnr_sent += 1
            return SType.RNR
        if self.seq_error:
            self.counters.rej_sent += 1
            return SType.REJ
        return SType.RR

    def _up(self, params: LinkParams) -> None:
        self.params = params
        self.vr = 0
        self.window.clear()
        self.seq_error = self.peer_busy = False
        self.last_heard_us = self.now
        self.counters.connects += 1
        self.events.append(LinkEvent(self.now, "up", f"connected at {params.baud} baud", self.peer))
        log.info("%s: link up with 0x%08X at %d baud", self.role, self.peer or 0, params.baud)

    def _down(self, reason: str) -> None:
        if self.params is None:
            return
        self.params = None
        self.conn = BROADCAST_CONN
        self.counters.bytes_discarded += self.window.clear() + len(self.pending)
        self.pending.clear()
        self.events.append(LinkEvent(self.now, "down", reason, self.peer))
        log.info("%s: link down (%s)", self.role, reason)


# --- primary (the phone) ----------------------------------------------------------------------------------------------


class PrimaryState(enum.Enum):
    NDM = "ndm"  # normal disconnected mode: discover when due
    QUERY = "query"  # XID sent, waiting for a response in the slot
    SETUP = "setup"  # SNRM sent, waiting for UA
    XMIT = "xmit"  # connected, holding the poll token
    RECV = "recv"  # connected, token passed: waiting for the final frame
    SCLOSE = "sclose"  # DISC sent, waiting for UA or DM

    # Members are singletons compared by identity, so the identity hash is theirs; Enum's own __hash__ runs in
    # Python, and the station looks its handler up by state every tick.
    __hash__ = object.__hash__


@dataclass
class PrimaryTiming:
    query_timeout_us: int = 250_000  # one discovery slot: longer than the secondary's worst turnaround
    discovery_interval_us: int = 500_000  # pause between unanswered discoveries
    setup_timeout_us: int = 500_000
    setup_retries: int = 3
    idle_poll_us: int = 10_000  # poll this often when neither side had data (keeps event latency low)
    f_timer_us: int | None = None  # default: the peer's max turnaround plus two windows on the wire, plus slack
    close_retries: int = 3


class Primary(_Station):
    """The phone's IrLAP: discovers, connects, polls, disconnects. Data is always queued until connected."""

    role = "primary"

    def __init__(self, address: int, nickname: str = "Nokia 5500", qos: Qos | None = None,
                 hints: bytes = b"\x81\x01", timing: PrimaryTiming | None = None, conn: int = 0x01) -> None:
        # hints: PnP + "more hints", then telephony (IrLMP hint bits)
        super().__init__(address, nickname, qos or Qos.station(), hints)
        self.timing = timing or PrimaryTiming()
        self.state = PrimaryState.NDM
        self.auto_connect = True
        self._new_conn = conn
        self._deadline = 0  # the state's timer (query, setup, F-timer, close)
        self._next_poll_us = 0
        self._retries = 0
        self._answer_had_data = False

    def disconnect(self) -> None:
        """Close the link with DISC and stay disconnected until `connect()`."""
        self.auto_connect = False
        if self.params is not None:
            self._retries = 0
            self._send_disc()
        elif self.state is not PrimaryState.NDM:
            self.state = PrimaryState.NDM

    def connect(self) -> None:
        self.auto_connect = True

    @property
    def f_timer_us(self) -> int:
        """How long to wait for the final frame: our burst on the wire, the secondary's turnaround budget (its
        max turnaround bounds its answer, §6.6.3), and slack for a paced answer."""
        if self.timing.f_timer_us is not None:
            return self.timing.f_timer_us
        p = self.params
        assert p is not None
        burst = frame_time_us(p.tx_window * (p.tx_data_size + 8 + p.tx_xbofs), p.baud)
        return 2 * burst + p.peer_max_turnaround_us + 50_000

    # NDM: start a discovery when due ------------------------------------------------------------------------------

    def _tick_ndm(self) -> None:
        if self.auto_connect and self.now >= self._deadline:
            self.counters.discoveries += 1
            self._emit(u_frame(BROADCAST_CONN, True, UType.XID_CMD, True, Xid(self.address, BROADCAST_DEVICE).encode()))
            self.state = PrimaryState.QUERY
            self._deadline = self.now + self.timing.query_timeout_us

    def _rx_ndm(self, frame: Frame) -> None:
        self.counters.ignored += 1

    # QUERY: one slot for an answer; then the final slot and SNRM ---------------------------------------------------

    def _tick_query(self) -> None:
        if self.now >= self._deadline:
            self.counters.discovery_timeouts += 1
            self.state = PrimaryState.NDM
            self._deadline = self.now + self.timing.discovery_interval_us

    def _rx_query(self, frame: Frame) -> None:
        if frame.kind != "U" or frame.utype != UType.XID_RSP or frame.command:
            self.counters.ignored += 1
            return
        try:
            xid = Xid.decode(frame.info)
        except FrameError as exc:
            self.counters.malformed += 1
            log.debug("primary: bad XID response: %s", exc)
            return
        if xid.dest != self.address:
            self.counters.ignored += 1
            return
        self.peer, self.peer_nickname = xid.source, nickname_of(xid.discovery)
        final = Xid(self.address, BROADCAST_DEVICE, slot=XID_FINAL_SLOT,
                    discovery=discovery_info(self.hints, self.nickname))
        self._emit(u_frame(BROADCAST_CONN, True, UType.XID_CMD, True, final.encode()))
        self._retries = 0
        self._send_snrm()

    def _send_snrm(self) -> None:
        assert self.peer is not None
        info = Connect(self.address, self.peer, self._new_conn, self.qos).encode()
        self._emit(u_frame(BROADCAST_CONN, True, UType.SNRM, True, info))
        self.state = PrimaryState.SETUP
        self._deadline = self.now + self.timing.setup_timeout_us

    # SETUP: UA carries the secondary's parameters ----------------------------------------------------------------

    def _tick_setup(self) -> None:
        if self.now < self._deadline:
            return
        self.counters.setup_timeouts += 1
        self._retries += 1
        if self._retries >= self.timing.setup_retries:
            self.state = PrimaryState.NDM
            self._deadline = self.now + self.timing.discovery_interval_us
        else:
            self._send_snrm()

    def _rx_setup(self, frame: Frame) -> None:
        if frame.kind != "U" or frame.command:
            self.counters.ignored += 1
            return
        if frame.utype == UType.DM:
            self.state = PrimaryState.NDM
            self._deadline = self.now + self.timing.discovery_interval_us
            return
        if frame.utype != UType.UA or frame.conn != self._new_conn:
            self.counters.ignored += 1
            return
        try:
            ua = Connect.decode(frame.info, with_conn=False)
            if ua.source != self.peer or ua.dest != self.address:
                self.counters.ignored += 1
                return
            params = negotiate(self.qos, ua.qos)
        except FrameError as exc:
            self.counters.negotiation_failures += 1
            log.warning("primary: connection refused: %s", exc)
            self.state = PrimaryState.NDM
            self._deadline = self.now + self.timing.discovery_interval_us
            return
        self.conn = self._new_conn
        self._up(params)
        self.state = PrimaryState.XMIT
        self._next_poll_us = self.now + params.peer_min_turnaround_us

    # XMIT: we hold the token; poll when there is data or the idle interval is over ------------------------------

    def _tick_xmit(self) -> None:
        p = self.params
        assert p is not None
        if self.now - self.last_heard_us >= p.link_disconnect_us:  # what `_link_timed_out` tests first
            self._link_timed_out()
            return
        has_work = bool(self.pending) or self.window.sent < len(self.window.frames) or self.seq_error
        if has_work:  # send as soon as the secondary can listen again (its minimum turnaround)
            if self.now < self.last_heard_us + p.peer_min_turnaround_us:
                return
        elif self.now < self._next_poll_us:
            return
        self._answer_had_data = False
        self._burst(command=True)
        self.state = PrimaryState.RECV
        self._deadline = self.now + self.f_timer_us

    def _rx_xmit(self, frame: Frame) -> None:
        self.counters.ignored += 1  # the secondary may only send when polled

    # RECV: the secondary's answer, ending with F -------------------------------------------------------------------

    def _tick_recv(self) -> None:
        if self.now - self.last_heard_us >= self.params.link_disconnect_us:  # what `_link_timed_out` tests first
            self._link_timed_out()
            return
        if self.now >= self._deadline:  # the F-timer: the poll or its answer was lost; poll again
            self.counters.f_timer_expiries += 1
            self._emit_supervisory(True, self._supervisory(), self.vr)
            self._deadline = self.now + self.f_timer_us

    def _rx_recv(self, frame: Frame) -> None:
        if frame.conn != self.conn or frame.command:
            self.counters.ignored += 1
            return
        control = frame.control  # the kind and P/F from its bits (`Frame.kind`, `Frame.pf`), read once
        if control & 0x03 == 0x03:  # U
            self._rx_recv_unnumbered(frame)
            return
        if not self._take_ack(frame):
            return
        self.last_heard_us = self.now
        if not control & 0x01:  # I
            self._answer_had_data = True
            self._take_data(frame)
        else:
            self._take_supervisory(frame)
        if control & PF:  # the token is back: resend whatever is still unacknowledged (go-back-N)
            self.window.go_back()
            self.state = PrimaryState.XMIT
            # a secondary that just sent data may have more: poll again at once, else back off
            gap = self.params.peer_min_turnaround_us if self._answer_had_data else self.timing.idle_poll_us
            self._next_poll_us = self.now + gap

    def _rx_recv_unnumbered(self, frame: Frame) -> None:
        if frame.utype in (UType.DM, UType.FRMR, UType.DISC):
            self.counters.disconnects += 1
            self._down(f"secondary sent {UType(frame.utype).name}")
            self.state = PrimaryState.NDM
            self._deadline = self.now  # the secondary is there and listening: connect again at once
        else:
            self.counters.ignored += 1

    def _link_timed_out(self) -> bool:
        p = self.params
        assert p is not None
        if self.now - self.last_heard_us < p.link_disconnect_us:
            return False
        self.counters.link_lost += 1
        self._down(f"no answer for {p.link_disconnect_us // 1000} ms (link-disconnect time)")
        self.state = PrimaryState.NDM
        self._deadline = self.now  # try to find the secondary again at once
        return True

    # SCLOSE: DISC until UA or DM ------------------------------------------------------------------------------------

    def _send_disc(self) -> None:
        self._emit(u_frame(self.conn, True, UType.DISC, True))
        self.state = PrimaryState.SCLOSE
        self._deadline = self.now + self.f_timer_us

    def _tick_sclose(self) -> None:
        if self.now < self._deadline:
            return
        self._retries += 1
        if self._retries >= self.timing.close_retries:
            self._closed("DISC unanswered")
        else:
            self._send_disc()

    def _rx_sclose(self, frame: Frame) -> None:
        if frame.conn == self.conn and not frame.command and frame.kind == "U" and frame.utype in (UType.UA, UType.DM):
            self._closed("closed by primary")
        else:
            self.counters.ignored += 1

    def _closed(self, reason: str) -> None:
        self.counters.disconnects += 1
        self._down(reason)
        self.state = PrimaryState.NDM
        self._deadline = self.now + self.timing.discovery_interval_us

    _rx_handlers = {
        PrimaryState.NDM: _rx_ndm, PrimaryState.QUERY: _rx_query, PrimaryState.SETUP: _rx_setup,
        PrimaryState.XMIT: _rx_xmit, PrimaryState.RECV: _rx_recv, PrimaryState.SCLOSE: _rx_sclose,
    }
    _tick_handlers = {
        PrimaryState.NDM: _tick_ndm, PrimaryState.QUERY: _tick_query, PrimaryState.SETUP: _tick_setup,
        PrimaryState.XMIT: _tick_xmit, PrimaryState.RECV: _tick_recv, PrimaryState.SCLOSE: _tick_sclose,
    }


# --- secondary (the MCP2150) --------------------------------------------------------------------------------------


class SecondaryState(enum.Enum):
    NDM = "ndm"  # answers discovery and SNRM
    NRM = "nrm"  # connected: answers polls

    # Members are singletons compared by identity, so the identity hash is theirs; Enum's own __hash__ runs in
    # Python, and the station looks its handler up by state every tick.
    __hash__ = object.__hash__


@dataclass
class SecondaryTiming:
    turnaround_us: int = 5_000  # from receiving a poll to answering it (the MCP2150 may need up to ~100 ms)


class Secondary(_Station):
    """The MCP2150's IrLAP: only ever answers. Its answer to a poll goes out `turnaround_us` later."""

    role = "secondary"

    def __init__(self, address: int, nickname: str = "MCP2150", qos: Qos | None = None,
                 hints: bytes = b"\x80\x04", timing: SecondaryTiming | None = None) -> None:
        # hints: "more hints", then IrCOMM (IrLMP hint bits)
        super().__init__(address, nickname, qos or Qos.station(data_size=64, window=1, max_turnaround_ms=100,
                                                               link_disconnect_s=40), hints)
        self.timing = timing or SecondaryTiming()
        self.state = SecondaryState.NDM
        self._answer_at: int | None = None  # when the pending answer to a poll goes out
        self._answer: str = ""  # "xid" | "ua" | "dm" | "poll" | "disc"
        self._primary_qos: Qos | None = None
        self._xid_from = BROADCAST_DEVICE
        self._dm_conn = BROADCAST_CONN  # the connection a DM answers (broadcast for a refused SNRM)

    def reset(self) -> None:
        """Power-cycle the chip: the connection is forgotten at once (the primary learns it from our DM)."""
        self._answer_at = None
        self._down("secondary reset")
        self.state = SecondaryState.NDM

    def _schedule(self, what: str) -> None:
        if self._answer_at is None:
            self._answer_at = self.now + self.timing.turnaround_us
        self._answer = what

    def _answer_due(self) -> str | None:
        if self._answer_at is None or self.now < self._answer_at:
            return None
        self._answer_at = None
        return self._answer

    # NDM: discovery and connection requests ------------------------------------------------------------------------

    def _tick_ndm(self) -> None:
        what = self._answer_due()
        if what == "xid":
            rsp = Xid(self.address, self._xid_from, discovery=discovery_info(self.hints, self.nickname))
            self._emit(u_frame(BROADCAST_CONN, False, UType.XID_RSP, True, rsp.encode()))
        elif what == "ua":
            assert self._primary_qos is not None and self.peer is not None
            ua = Connect(self.address, self.peer, None, self.qos).encode()
            self._emit(u_frame(self.conn, False, UType.UA, True, ua))
            self._up(negotiate(self.qos, self._primary_qos))
            self.state = SecondaryState.NRM
        elif what == "dm":
            self._emit(u_frame(self._dm_conn, False, UType.DM, True))
            self._dm_conn = BROADCAST_CONN

    def _rx_ndm(self, frame: Frame) -> None:
        if frame.kind != "U" and frame.command and frame.pf and frame.conn != BROADCAST_CONN:
            # a primary still polling a connection we have dropped: DM tells it at once (§6.4.3)
            self.counters.ignored += 1
            self._dm_conn = frame.conn
            self._schedule("dm")
            return
        if frame.kind != "U" or not frame.command:
            self.counters.ignored += 1
            return
        if frame.utype == UType.XID_CMD:
            self._rx_xid(frame)
        elif frame.utype == UType.SNRM:
            self._rx_snrm(frame)
        elif frame.utype == UType.DISC:
            self._dm_conn = frame.conn
            self._schedule("dm")
        else:
            self.counters.ignored += 1

    def _rx_xid(self, frame: Frame) -> None:
        try:
            xid = Xid.decode(frame.info)
        except FrameError as exc:
            self.counters.malformed += 1
            log.debug("secondary: bad XID: %s", exc)
            return
        if xid.dest not in (BROADCAST_DEVICE, self.address):
            self.counters.ignored += 1
            return
        if xid.slot == XID_FINAL_SLOT:  # the primary's own discovery information
            self.peer, self.peer_nickname = xid.source, nickname_of(xid.discovery)
            return
        self._xid_from = xid.source
        self._schedule("xid")

    def _rx_snrm(self, frame: Frame) -> None:
        try:
            snrm = Connect.decode(frame.info, with_conn=True)
            if snrm.dest != self.address:
                self.counters.ignored += 1
                return
            negotiate(self.qos, snrm.qos)
        except FrameError as exc:
            self.counters.negotiation_failures += 1
            log.warning("secondary: refusing SNRM: %s", exc)
            self._schedule("dm")
            return
        assert snrm.conn is not None
        self.peer, self.conn, self._primary_qos = snrm.source, snrm.conn, snrm.qos
        self._schedule("ua")

    # NRM: answer polls; watch for the primary going silent ------------------------------------------------------------

    def _tick_nrm(self) -> None:
        p = self.params
        assert p is not None
        at = self._answer_at
        what = None if at is None or self.now < at else self._answer_due()  # no call while no answer is due
        if what == "poll":
            self._burst(command=False)
        elif what == "ua":  # a repeated SNRM: our first UA was lost
            self._emit(u_frame(self.conn, False, UType.UA, True,
                               Connect(self.address, self.peer or 0, None, self.qos).encode()))
        elif what == "disc":
            self._emit(u_frame(self.conn, False, UType.UA, True))
            self.counters.disconnects += 1
            self._down("disconnected by primary")
            self.state = SecondaryState.NDM
            return
        if self.now - self.last_heard_us >= p.link_disconnect_us:
            self.counters.link_lost += 1
            self._answer_at = None
            self._down(f"no poll for {p.link_disconnect_us // 1000} ms (link-disconnect time)")
            self.state = SecondaryState.NDM

    def _rx_nrm(self, frame: Frame) -> None:
        control = frame.control  # the kind and P/F from its bits (`Frame.kind`, `Frame.pf`), read once
        unnumbered = control & 0x03 == 0x03
        if unnumbered and frame.command and frame.utype in (UType.XID_CMD, UType.SNRM):
            self._rx_nrm_restart(frame)
            return
        if frame.conn != self.conn or not frame.command:
            self.counters.ignored += 1
            return
        if unnumbered:
            if frame.utype == UType.DISC:
                self.last_heard_us = self.now
                self._schedule("disc")
            else:
                self.counters.ignored += 1
            return
        if not self._take_ack(frame):
            return
        self.last_heard_us = self.now
        if not control & 0x01:  # I
            self._take_data(frame)
        else:
            self._take_supervisory(frame)
        if control & PF:  # our turn: everything still unacknowledged goes again (go-back-N)
            self.window.go_back()
            self._schedule("poll")

    def _rx_nrm_restart(self, frame: Frame) -> None:
        """The primary is discovering or connecting again: it has given up on this connection."""
        if frame.utype == UType.SNRM:
            try:
                snrm = Connect.decode(frame.info, with_conn=True)
            except FrameError:
                self.counters.malformed += 1
                return
            if snrm.source == self.peer and snrm.conn == self.conn:
                # the primary is still in set-up, so it never saw our UA nor sent data: repeat the UA
                self.vr = 0
                self.window.clear()
                self.last_heard_us = self.now
                self._schedule("ua")
                return
        self.counters.link_lost += 1
        self._answer_at = None
        self._down("primary restarted the connection")
        self.state = SecondaryState.NDM
        self._rx_ndm(frame)

    _rx_handlers = {SecondaryState.NDM: _rx_ndm, SecondaryState.NRM: _rx_nrm}
    _tick_handlers = {SecondaryState.NDM: _tick_ndm, SecondaryState.NRM: _tick_nrm}
