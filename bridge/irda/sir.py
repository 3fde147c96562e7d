"""SIR framing (IrDA 115.2 kbit/s and below): byte stuffing, the X-25 FCS and a receive state machine.

The wire carries frames as `XBOF* BOF payload FCS EOF`, with BOF, EOF and CE inside the frame sent as
`CE, byte ^ 0x20` (IrLAP 1.1 §10.1 "asynchronous transparency"; Linux `include/net/irda/wrapper.h`). The FCS is
CRC-16/X-25 over the unescaped payload, sent low byte first. The receiver is a four-state machine, one method per
state, in which every (state, byte kind) pair has a deliberate answer, so a corrupted wire can only ever produce
counted drops, never an exception or a hang.
"""

from __future__ import annotations

import enum
import logging
import re
from dataclasses import dataclass, field

from bridge import crc

log = logging.getLogger(__name__)

XBOF = 0xFF  # extra beginning-of-frame filler (turnaround padding)
BOF = 0xC0  # beginning of frame
EOF = 0xC1  # end of frame
CE = 0x7D  # control escape
TRANS = 0x20  # transparency mask XOR-ed into an escaped byte
DEFAULT_XBOFS = 10  # extra BOFs sent before the connection negotiated a number (IrLAP §6.6.7)
MAX_XBOFS = 163  # the cap Linux uses for turnaround fillers
FCS_LEN = 2
DEFAULT_MAX_FRAME = 2048 + 2  # largest IrLAP data size plus address and control bytes
SEEN_KEPT = 256  # wire chunks a receiver remembers with the frames they gave (SirReceiver.feed)
SEEN_MAX_CHUNK = 64  # ... if no longer than this: polls and short answers repeat, data frames do not
WRAPPED_KEPT = 256  # short frames kept wrapped (wrap)

_SPECIAL = frozenset((BOF, EOF, CE))
_SPECIAL_RE = re.compile(b"[\\xc0\\xc1\\x7d]")  # BOF, EOF, CE: the bytes that end a run of payload
_NOT_XBOF_RE = re.compile(b"[^\\xff]")
_CE, _BOF, _EOF = bytes((CE,)), bytes((BOF,)), bytes((EOF,))
_CE_ESCAPED, _BOF_ESCAPED, _EOF_ESCAPED = (bytes((CE, b ^ TRANS)) for b in (CE, BOF, EOF))


def fcs(data: bytes) -> int:
    """The frame check sequence of `data` (CRC-16/X-25; 0x906E for b"123456789")."""
    return crc.x25(data)


def stuff(data: bytes) -> bytes:
    """Escape BOF, EOF and CE as `CE, byte ^ 0x20`: the only transparency rule SIR has."""
    data = bytes(data)
    if _SPECIAL_RE.search(data) is None:
        return data
    # CE first: the CEs the next two replacements insert must not be escaped again (0xE0 and 0xE1 are ordinary).
    return data.replace(_CE, _CE_ESCAPED).replace(_BOF, _BOF_ESCAPED).replace(_EOF, _EOF_ESCAPED)


def stuff_bytewise(data: bytes) -> bytes:
    """`stuff` one byte at a time: the definition (tests hold `stuff` to it)."""
    out = bytearray()
    for byte in data:
        if byte in _SPECIAL:
            out.append(CE)
            out.append(byte ^ TRANS)
        else:
            out.append(byte)
    return bytes(out)


_XBOFS = [bytes((XBOF,)) * n + bytes((BOF,)) for n in range(MAX_XBOFS + 1)]  # the fillers and BOF, per count


def wrap(payload: bytes, xbofs: int = 0) -> bytes:
    """One SIR frame: `xbofs` fillers, BOF, escaped payload and FCS (low byte first), EOF."""
    if not 0 <= xbofs <= MAX_XBOFS:
        raise ValueError(f"xbofs must be 0..{MAX_XBOFS}, got {xbofs}")
    short = len(payload) <= 4 and type(payload) is bytes  # a supervisory or bare unnumbered frame: they repeat
    if short:
        got = _wrapped.get((payload, xbofs))
        if got is not None:
            return got
    check = fcs(payload)
    out = _XBOFS[xbofs] + stuff(payload + bytes((check & 0xFF, check >> 8))) + _EOF
    if short:
        if len(_wrapped) >= WRAPPED_KEPT:
            del _wrapped[next(iter(_wrapped))]  # the oldest
        _wrapped[(payload, xbofs)] = out
    return out


_wrapped: dict[tuple[bytes, int], bytes] = {}


class RxState(enum.Enum):
    OUTSIDE_FRAME = 0  # hunting for a BOF; XBOFs and line noise are skipped here
    BEGIN_FRAME = 1  # saw BOF; more BOFs may follow
    LINK_ESCAPE = 2  # saw CE; the next byte is XOR-ed with 0x20
    INSIDE_FRAME = 3  # collecting payload bytes

    # Members are singletons compared by identity, so the identity hash is theirs; Enum's own __hash__ runs in
    # Python, and the station looks its handler up by state every tick.
    __hash__ = object.__hash__


@dataclass
class SirCounters:
    rx_frames: int = 0  # good frames delivered
    rx_bytes: int = 0  # payload bytes in good frames
    rx_crc_errors: int = 0  # EOF reached with a bad residue
    rx_runts: int = 0  # EOF after fewer bytes than an FCS
    rx_aborted: int = 0  # BOF inside a frame (the sender restarted) or EOF right after CE
    rx_missed: int = 0  # EOF outside a frame: the start of that frame was lost
    rx_overflow: int = 0  # frame longer than the receiver's capacity
    rx_escape_errors: int = 0  # CE followed by CE: undefined by the spec, frame abandoned
    rx_noise_bytes: int = 0  # non-BOF bytes outside a frame (XBOF fillers are not noise)


@dataclass
class SirReceiver:
    """Push wire bytes in with `feed`; payloads of good frames (FCS removed) come out.

    `max_frame` is the largest payload accepted (without FCS); longer frames are dropped and counted as overflow.
    """

    max_frame: int = DEFAULT_MAX_FRAME
    counters: SirCounters = field(default_factory=SirCounters)
    state: RxState = RxState.OUTSIDE_FRAME
    media_busy: bool = False  # set by any byte outside a frame: the link layer's carrier sense
    _buf: bytearray = field(default_factory=bytearray)
    _seen: dict[bytes, tuple[tuple[bytes, ...], int]] = field(default_factory=dict, repr=False, compare=False)

    def feed(self, data: bytes) -> list[bytes]:
        """Wire bytes in, good frames' payloads out.

        A chunk that starts between frames and leaves the receiver between frames, having only delivered frames
        (no noise, no error, no overflow: only `rx_frames` and `rx_bytes` moved), is remembered with its frames:
        the link's pollers send the same few frames over and over, and the state machine's answer to the same
        bytes from the same state is the same.
        """
        if type(data) is bytes and len(data) <= SEEN_MAX_CHUNK and self.state is RxState.OUTSIDE_FRAME \
                and not self._buf:
            seen = self._seen.get(data)
            if seen is not None:
                frames, nbytes = seen
                self.counters.rx_frames += len(frames)
                self.counters.rx_bytes += nbytes
                return list(frames)
            before = dict(vars(self.counters))
            frames = self._feed(data)
            if self.state is RxState.OUTSIDE_FRAME and not self._buf:
                nbytes = sum(len(f) for f in frames)
                before["rx_frames"] += len(frames)
                before["rx_bytes"] += nbytes
                if before == vars(self.counters):
                    if len(self._seen) >= SEEN_KEPT:
                        del self._seen[next(iter(self._seen))]  # the oldest
                    self._seen[data] = (tuple(frames), nbytes)
            return frames
        return self._feed(data)

    def _feed(self, data: bytes) -> list[bytes]:
        # The state machine decides every byte; two runs it would walk one byte at a time with nothing to decide
        # are taken whole: ordinary payload bytes inside a frame (stored in one go while they fit the frame's
        # capacity) and XBOF fillers outside one (ignored). Bytes, counters and states come out the same.
        if not isinstance(data, (bytes, bytearray)):
            data = bytes(data)
        frames: list[bytes] = []
        handlers = self._handlers
        inside, begin, outside = RxState.INSIDE_FRAME, RxState.BEGIN_FRAME, RxState.OUTSIDE_FRAME
        cap = self.max_frame + FCS_LEN
        i, n = 0, len(data)
        while i < n:
            state = self.state
            if state is inside or state is begin:
                m = _SPECIAL_RE.search(data, i)
                j = m.start() if m is not None else n
                if j > i and len(self._buf) + (j - i) <= cap:
                    self._buf += data[i:j]
                    self.state = inside
                    i = j
                    continue
            elif state is outside and data[i] == XBOF:
                m = _NOT_XBOF_RE.search(data, i)
                i = m.start() if m is not None else n
                continue
            frame = handlers[state](self, data[i])
            i += 1
            if frame is not None:
                frames.append(frame)
        return frames

    def reset(self) -> None:
        self.state = RxState.OUTSIDE_FRAME
        self._buf.clear()

    # one method per state --------------------------------------------------------------------------------------

    def _outside_frame(self, byte: int) -> bytes | None:
        if byte == BOF:
            self._start()
        elif byte == EOF:  # the end of a frame whose beginning we never saw
            self.counters.rx_missed += 1
            self.media_busy = True
        elif byte != XBOF:  # noise (or a CE / data byte of a frame we joined late)
            self.counters.rx_noise_bytes += 1
            self.media_busy = True
        return None

    def _begin_frame(self, byte: int) -> bytes | None:
        if byte == BOF:  # repeated BOFs are allowed
            pass
        elif byte == CE:
            self.state = RxState.LINK_ESCAPE
        elif byte == EOF:  # BOF EOF: an empty frame, shorter than any FCS
            self.counters.rx_runts += 1
            self.state = RxState.OUTSIDE_FRAME
        else:
            self._store(byte)
        return None

    def _link_escape(self, byte: int) -> bytes | None:
        if byte == BOF:  # the sender restarted: abandon this frame, begin the next
            self.counters.rx_aborted += 1
            self._start()
        elif byte == EOF:  # CE EOF is the IrLAP abort sequence
            self.counters.rx_aborted += 1
            self.reset()
        elif byte == CE:  # CE CE is not defined; treat as a corrupted frame rather than guess
            self.counters.rx_escape_errors += 1
            self.reset()
        else:  # IrLAP §10.1.3: complement bit 5 of the escaped byte
            self._store(byte ^ TRANS)
        return None

    def _inside_frame(self, byte: int) -> bytes | None:
        if byte == CE:
            self.state = RxState.LINK_ESCAPE
        elif byte == EOF:
            return self._end()
        elif byte == BOF:  # a new frame began before this one ended
            self.counters.rx_aborted += 1
            self._start()
        else:
            self._store(byte)
        return None

    _handlers = {
        RxState.OUTSIDE_FRAME: _outside_frame,
        RxState.BEGIN_FRAME: _begin_frame,
        RxState.LINK_ESCAPE: _link_escape,
        RxState.INSIDE_FRAME: _inside_frame,
    }

    # helpers ---------------------------------------------------------------------------------------------------

    def _start(self) -> None:
        self._buf.clear()
        self.state = RxState.BEGIN_FRAME

    def _store(self, byte: int) -> None:
        if len(self._buf) >= self.max_frame + FCS_LEN:
            self.counters.rx_overflow += 1
            self.reset()
            return
        self._buf.append(byte)
        self.state = RxState.INSIDE_FRAME

    def _end(self) -> bytes | None:
        buf = self._buf
        self.state = RxState.OUTSIDE_FRAME
        if len(buf) < FCS_LEN:
            self.counters.rx_runts += 1
            buf.clear()
            return None
        if not crc.residue_ok(bytes(buf)):
            self.counters.rx_crc_errors += 1
            log.debug("SIR frame of %d bytes dropped: bad FCS", len(buf))
            buf.clear()
            return None
        payload = bytes(buf[:-FCS_LEN])
        buf.clear()
        self.counters.rx_frames += 1
        self.counters.rx_bytes += len(payload)
        return payload
