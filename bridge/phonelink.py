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
