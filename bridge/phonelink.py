"""The phone <-> controller message protocol (carried over the IrDA link, or any serial port).

The MCP2150 hands the controller a plain byte stream, so every message frames itself:

    A5 5A | version | type | seq | length (u16 LE) | payload (length bytes) | FCS (CRC-16/X-25 of version..payload, LE)

`seq` pairs a reply with its request; events carry the controller's own counter. Messages are length-checked and
CRC-checked; the parser resynchronises on the next `A5 5A` after garbage and counts what it threw away. The full
message table is in docs/phonelink.md.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, field

from bridge import crc
from bridge.errors import ProtocolError

SYNC = b"\xa5\x5a"
VERSION = 1
HEADER = struct.Struct("<BBBH")  # version, type, seq, length
MAX_PAYLOAD = 1024
OVERHEAD = len(SYNC) + HEADER.size + 2


class MsgType(enum.IntEnum):
    # requests (phone -> controller)
    HELLO = 0x01
    PLAY = 0x02
    STOP = 0x03
    STATUS = 0x04
    DXL = 0x05
    RECOVER = 0x06
    HALT = 0x07
    FLASH_ERASE = 0x10
    FLASH_WRITE = 0x11
    FLASH_VERIFY = 0x12
    FLASH_COMMIT = 0x13
    REBOOT = 0x14
    FLASH_READ = 0x15
    # replies (controller -> phone)
    ERROR = 0x7F
    ACK = 0x80
    IDENTITY = 0x81
    STATUS_REPLY = 0x84
    DXL_REPLY = 0x85
    VERIFY_REPLY = 0x92
    FLASH_DATA = 0x95
    # events (controller -> phone, unsolicited)
    MOTION_DONE = 0xA0
    ALARM = 0xA1


class ErrorCode(enum.IntEnum):
    UNKNOWN_TYPE = 1
    BAD_LENGTH = 2
    BAD_VERSION = 3
    BAD_ARGUMENT = 4
    BUSY = 5
    ALARM_ACTIVE = 6
    FLASH = 7
    NO_SUCH_PAGE = 8


class MotionResult(enum.IntEnum):
    COMPLETED = 0
    STOPPED = 1
    HALTED = 2  # stopped by the load guard or a HALT


@dataclass(frozen=True)
class Message:
    type: int
    seq: int = 0
    payload: bytes = b""
    version: int = VERSION

    def encode(self) -> bytes:
        if len(self.payload) > MAX_PAYLOAD:
            raise ValueError(f"payload of {len(self.payload)} bytes exceeds {MAX_PAYLOAD}")
        body = HEADER.pack(self.version & 0xFF, self.type & 0xFF, self.seq & 0xFF, len(self.payload)) + self.payload
        return SYNC + body + struct.pack("<H", crc.x25(body))

    def name(self) -> str:
        try:
            return MsgType(self.type).name
        except ValueError:
            return f"0x{self.type:02X}"


@dataclass
class ParserCounters:
    messages: int = 0
    crc_errors: int = 0
    length_errors: int = 0
    garbage_bytes: int = 0


@dataclass
class MessageParser:
    """Push bytes in with `feed`; complete, CRC-valid messages come out. Never raises on bad input."""

    max_payload: int = MAX_PAYLOAD
    counters: ParserCounters = field(default_factory=ParserCounters)
    _buf: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes) -> list[Message]:
        if not data and not self._buf:
            return []  # polled every tick: nothing new, nothing held (what the hunt below gives)
        self._buf += data
        out: list[Message] = []
        buf = self._buf
        while True:
            start = buf.find(SYNC)
            if start < 0:
                keep = 1 if buf.endswith(SYNC[:1]) else 0
                self.counters.garbage_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.counters.garbage_bytes += start
                del buf[:start]
            if len(buf) < len(SYNC) + HEADER.size:
                break
            version, mtype, seq, length = HEADER.unpack_from(buf, len(SYNC))
            if length > self.max_payload:
                self.counters.length_errors += 1
                del buf[:1]
                continue
            total = len(SYNC) + HEADER.size + length + 2
            if len(buf) < total:
                break
            body = bytes(buf[len(SYNC) : total - 2])
            (fcs,) = struct.unpack_from("<H", buf, total - 2)
            if crc.x25(body) != fcs:
                self.counters.crc_errors += 1
                del buf[:1]
                continue
            del buf[:total]
            self.counters.messages += 1
            out.append(Message(mtype, seq, body[HEADER.size :], version))
        return out


# Typed payload helpers ------------------------------------------------------------------------------------------

def play(seq: int, page: int, count: int = 0) -> Message:
    """Play `page`; a looping page repeats `count` times before the controller requests a stop (0 = until STOP)."""
    return Message(MsgType.PLAY, seq, struct.pack("<HB", page, count))


def ack(seq: int, of_type: int) -> Message:
    return Message(MsgType.ACK, seq, bytes([of_type & 0xFF]))


def error(seq: int, of_type: int, code: ErrorCode, detail: str = "") -> Message:
    return Message(MsgType.ERROR, seq, bytes([of_type & 0xFF, int(code)]) + detail.encode()[:200])


def motion_done(seq: int, page: int, result: MotionResult, steps: int) -> Message:
    return Message(MsgType.MOTION_DONE, seq, struct.pack("<HBH", page, int(result), steps))


def alarm(seq: int, servo_id: int, error_bits: int, load: int) -> Message:
    return Message(MsgType.ALARM, seq, struct.pack("<BBH", servo_id, error_bits, load))


def hello(seq: int) -> Message:
    return Message(MsgType.HELLO, seq)


def stop(seq: int) -> Message:
    """End a looping chain at its exit page (MOTION_DONE follows with result STOPPED)."""
    return Message(MsgType.STOP, seq)


def halt(seq: int) -> Message:
    """Stop at once, mid-step (MOTION_DONE follows with result HALTED)."""
    return Message(MsgType.HALT, seq)


def status(seq: int) -> Message:
    return Message(MsgType.STATUS, seq)


def recover(seq: int) -> Message:
    """Clear a load-guard alarm and restore full torque."""
    return Message(MsgType.RECOVER, seq)


def reboot(seq: int) -> Message:
    return Message(MsgType.REBOOT, seq)


def dxl(seq: int, packet: bytes) -> Message:
    """Pass one Dynamixel Protocol 1.0 instruction packet through to the servo bus; DXL_REPLY carries the answer."""
    return Message(MsgType.DXL, seq, bytes(packet))


def flash_erase(seq: int) -> Message:
    """Start a new staged image (the active image is untouched until COMMIT)."""
    return Message(MsgType.FLASH_ERASE, seq)


FLASH_WRITE_MAX = MAX_PAYLOAD - 4  # data bytes per FLASH_WRITE


def flash_write(seq: int, offset: int, data: bytes) -> Message:
    if not 1 <= len(data) <= FLASH_WRITE_MAX:
        raise ValueError(f"FLASH_WRITE carries 1..{FLASH_WRITE_MAX} data bytes, got {len(data)}")
    return Message(MsgType.FLASH_WRITE, seq, struct.pack("<I", offset) + bytes(data))


def flash_verify(seq: int) -> Message:
    return Message(MsgType.FLASH_VERIFY, seq)


def flash_commit(seq: int, crc32: int | None = None) -> Message:
    """Make the staged image active; with `crc32` the controller refuses an image whose CRC-32 differs."""
    return Message(MsgType.FLASH_COMMIT, seq, b"" if crc32 is None else struct.pack("<I", crc32 & 0xFFFFFFFF))


def flash_read(seq: int, offset: int, length: int) -> Message:
    return Message(MsgType.FLASH_READ, seq, struct.pack("<IH", offset, length))


# Typed payload views (decoding) ---------------------------------------------------------------------------------


class PayloadError(ProtocolError):
    """A message whose payload does not match its type's layout; the text says which message and why."""


IDENTITY_HEAD = struct.Struct("<BBHIBB")  # fw major, fw minor, flash page size, slot size, slots, joints
STATUS_LAYOUT = struct.Struct("<BHBBHBB")  # flags, page, alarm servo, alarm error bits, alarm load, volts, temp
STATUS_BUSY, STATUS_ALARM, STATUS_TORQUE = 0x01, 0x02, 0x04


@dataclass(frozen=True)
class Identity:
    firmware: tuple[int, int]
    flash_page_size: int
    flash_slot_size: int
    flash_slots: int
    joints: int
    name: str


@dataclass(frozen=True)
class Status:
    busy: bool
    alarm_active: bool
    torque_on: bool
    page: int
    alarm_servo: int
    alarm_error_bits: int
    alarm_load: int
    voltage_dv: int  # highest servo supply voltage seen, in 0.1 V
    temperature_c: int  # hottest servo


@dataclass(frozen=True)
class ErrorReply:
    of_type: int
    code: int
    detail: str

    def code_name(self) -> str:
        try:
            return ErrorCode(self.code).name
        except ValueError:
            return f"code {self.code}"


@dataclass(frozen=True)
class MotionDone:
    page: int
    result: int
    steps: int


@dataclass(frozen=True)
class Alarm:
    servo_id: int
    error_bits: int
    load: int


def _unpack(msg: Message, layout: struct.Struct, exact: bool = True) -> tuple:
    size = len(msg.payload)
    if size < layout.size or (exact and size != layout.size):
        want = f"{layout.size}" if exact else f"at least {layout.size}"
        raise PayloadError(f"{msg.name()} (seq {msg.seq}) payload is {size} bytes, expected {want}")
    return layout.unpack_from(msg.payload)


def identity(seq: int, ident: Identity) -> Message:
    head = IDENTITY_HEAD.pack(*ident.firmware, ident.flash_page_size, ident.flash_slot_size, ident.flash_slots,
                              ident.joints)
    return Message(MsgType.IDENTITY, seq, head + ident.name.encode()[:64])


def decode_identity(msg: Message) -> Identity:
    major, minor, page, slot, slots, joints = _unpack(msg, IDENTITY_HEAD, exact=False)
    name = msg.payload[IDENTITY_HEAD.size :].decode("utf-8", "replace")
    return Identity((major, minor), page, slot, slots, joints, name)


def status_reply(seq: int, st: Status) -> Message:
    flags = (STATUS_BUSY if st.busy else 0) | (STATUS_ALARM if st.alarm_active else 0) | (
        STATUS_TORQUE if st.torque_on else 0)
    return Message(MsgType.STATUS_REPLY, seq, STATUS_LAYOUT.pack(flags, st.page, st.alarm_servo, st.alarm_error_bits,
                                                                 st.alarm_load, st.voltage_dv, st.temperature_c))


def decode_status(msg: Message) -> Status:
    flags, page, servo, bits, load, volts, temp = _unpack(msg, STATUS_LAYOUT)
    return Status(bool(flags & STATUS_BUSY), bool(flags & STATUS_ALARM), bool(flags & STATUS_TORQUE), page, servo,
                  bits, load, volts, temp)


def decode_error(msg: Message) -> ErrorReply:
    if len(msg.payload) < 2:
        raise PayloadError(f"ERROR (seq {msg.seq}) payload is {len(msg.payload)} bytes, expected at least 2")
    return ErrorReply(msg.payload[0], msg.payload[1], msg.payload[2:].decode("utf-8", "replace"))


def decode_ack(msg: Message) -> int:
    """The request type an ACK acknowledges."""
    if len(msg.payload) != 1:
        raise PayloadError(f"ACK (seq {msg.seq}) payload is {len(msg.payload)} bytes, expected 1")
    return msg.payload[0]


def decode_play(msg: Message) -> tuple[int, int]:
    """(page, count) of a PLAY request."""
    return _unpack(msg, struct.Struct("<HB"))


def decode_motion_done(msg: Message) -> MotionDone:
    return MotionDone(*_unpack(msg, struct.Struct("<HBH")))


def decode_alarm(msg: Message) -> Alarm:
    return Alarm(*_unpack(msg, struct.Struct("<BBH")))


def verify_reply(seq: int, length: int, crc32: int) -> Message:
    return Message(MsgType.VERIFY_REPLY, seq, struct.pack("<II", length, crc32 & 0xFFFFFFFF))


def decode_verify(msg: Message) -> tuple[int, int]:
    """(staged length, CRC-32 of the staged image) of a VERIFY_REPLY."""
    return _unpack(msg, struct.Struct("<II"))


def decode_flash_write(msg: Message) -> tuple[int, bytes]:
    if len(msg.payload) < 5:
        raise PayloadError(f"FLASH_WRITE (seq {msg.seq}) payload is {len(msg.payload)} bytes, expected at least 5")
    return struct.unpack_from("<I", msg.payload)[0], msg.payload[4:]


def decode_flash_read(msg: Message) -> tuple[int, int]:
    """(offset, length) of a FLASH_READ request."""
    return _unpack(msg, struct.Struct("<IH"))


def flash_data(seq: int, offset: int, data: bytes) -> Message:
    return Message(MsgType.FLASH_DATA, seq, struct.pack("<I", offset) + bytes(data))


def decode_flash_data(msg: Message) -> tuple[int, bytes]:
    if len(msg.payload) < 4:
        raise PayloadError(f"FLASH_DATA (seq {msg.seq}) payload is {len(msg.payload)} bytes, expected at least 4")
    return struct.unpack_from("<I", msg.payload)[0], msg.payload[4:]
