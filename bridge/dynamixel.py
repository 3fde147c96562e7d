"""Dynamixel Protocol 1.0: packet codec and a streaming, resynchronising parser.

Both ends of a servo bus use this module: the emulated servos (firmware_emu.bus) to read instructions and the
controller or a host tool to read status packets. The parser is push-based (`feed(bytes)`), never touches a port,
and behaves like the byte-level state machine in a servo: hunt for `FF FF`, take ID and LEN, collect LEN bytes,
check the sum. Facts and sources: ../shared/reference/dynamixel-ax12.md (ROBOTIS e-manual, protocol 1.0).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from bridge.errors import ProtocolError

HEADER = b"\xff\xff"
BROADCAST_ID = 0xFE
MAX_ID = 0xFD  # 0..253 address one device
#: A device drops a partial packet after this much silence inside it (e-manual, protocol 1.0).
INTRA_PACKET_GAP_US = 100_000
#: The AX-12A receive buffer is small; a LEN above 2 + this many parameters is rejected as oversized. 143 is the
#: largest packet the 1.0 protocol needs here (a SYNC WRITE of 4 bytes to 18 servos is 94 parameters); keep headroom.
DEFAULT_MAX_PARAMS = 143
PARSED_KEPT = 256  # whole packets a parser remembers by their bytes (PacketParser)


class Instruction(enum.IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    SYNC_WRITE = 0x83
    BULK_READ = 0x92  # MX series only; an AX bus ignores it (it is always broadcast)


# Plain-int names of the same codes and bits, for the engines' hot paths (an IntEnum member costs a lookup).
PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET = (int(i) for i in tuple(Instruction)[:6])
SYNC_WRITE, BULK_READ = int(Instruction.SYNC_WRITE), int(Instruction.BULK_READ)


class ErrorBit(enum.IntFlag):
    INPUT_VOLTAGE = 0x01
    ANGLE_LIMIT = 0x02
    OVERHEATING = 0x04
    RANGE = 0x08
    CHECKSUM = 0x10
    OVERLOAD = 0x20
    INSTRUCTION = 0x40


ERR_VOLTAGE, ERR_ANGLE, ERR_OVERHEAT, ERR_RANGE = (int(b) for b in tuple(ErrorBit)[:4])
ERR_CHECKSUM, ERR_OVERLOAD, ERR_INSTRUCTION = (int(b) for b in tuple(ErrorBit)[4:])


class DynamixelError(ProtocolError):
    """A packet that cannot be built (bad ID, too many parameters) — says which field and why."""


def checksum(body: bytes) -> int:
    """Protocol 1.0 checksum of ID..last parameter: the low byte of the bitwise NOT of the sum."""
    return (~sum(body)) & 0xFF


def _packet(device_id: int, code: int, params: bytes) -> bytes:
    if not 0 <= device_id <= 0xFE:
        raise DynamixelError(f"device id {device_id} outside 0..254")
    if not 0 <= code <= 0xFF:
        raise DynamixelError(f"instruction/error byte {code} outside 0..255")
    params = bytes(params)
    if len(params) > 253:
        raise DynamixelError(f"{len(params)} parameters do not fit a LEN byte (max 253)")
    body = bytes((device_id, len(params) + 2, code)) + params
    return HEADER + body + bytes((checksum(body),))


def instruction(device_id: int, inst: int, params: bytes = b"") -> bytes:
    """An instruction packet `FF FF ID LEN INST P.. CHK`."""
    return _packet(device_id, inst, params)


def status(device_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet `FF FF ID LEN ERR P.. CHK` (bit 7 of the error byte is always 0 on a real servo)."""
    return _packet(device_id, error & 0x7F, params)


def sync_write(addr: int, data_len: int, data: dict[int, bytes]) -> bytes:
    """SYNC WRITE of `data_len` bytes at `addr` to every id in `data` (always broadcast, never answered)."""
    if not 0 <= addr <= 0xFF or not 1 <= data_len <= 0xFF:
        raise DynamixelError(f"sync write address {addr} / length {data_len} out of range")
    params = bytearray((addr, data_len))
    for device_id, chunk in data.items():
        if len(chunk) != data_len:
            raise DynamixelError(f"sync write data for id {device_id} is {len(chunk)} bytes, expected {data_len}")
        if not 0 <= device_id <= MAX_ID:
            raise DynamixelError(f"sync write id {device_id} outside 0..253")
        params.append(device_id)
        params += chunk
    return instruction(BROADCAST_ID, SYNC_WRITE, bytes(params))


def read(device_id: int, addr: int, length: int) -> bytes:
    return instruction(device_id, READ, bytes((addr & 0xFF, length & 0xFF)))


def write(device_id: int, addr: int, data: bytes) -> bytes:
    return instruction(device_id, WRITE, bytes((addr & 0xFF,)) + bytes(data))


def u16(value: int) -> bytes:
    return bytes((value & 0xFF, (value >> 8) & 0xFF))


@dataclass(frozen=True, slots=True)  # slots: built for every packet on the wire
class Packet:
    """A parsed packet; `code` is the instruction (host → servo) or the error byte (servo → host)."""

    id: int
    code: int
    params: bytes = b""
    checksum_ok: bool = True

    def encode(self) -> bytes:
        return _packet(self.id, self.code, self.params)

    @property
    def error(self) -> int:
        return self.code

    def __len__(self) -> int:
        return 6 + len(self.params)


@dataclass
class ParserCounters:
    packets: int = 0
    checksum_errors: int = 0
    oversized: int = 0
    bad_length: int = 0
    garbage_bytes: int = 0
    gap_timeouts: int = 0


@dataclass
class PacketParser:
    """Push bytes in with `feed`; whole packets come out. Never raises on bad input.

    A packet with a bad checksum is consumed whole (a servo counts LEN bytes, it does not rescan them) and is only
    returned, with `checksum_ok=False`, when `keep_bad=True` (the bus server uses it to answer with the checksum
    error bit). A LEN below 2 or above `max_params + 2` cannot be a packet: the first `FF` is dropped and the hunt
    for a header starts again one byte later, so garbage never swallows a following good packet.
    """

    max_params: int = DEFAULT_MAX_PARAMS
    keep_bad: bool = False
    gap_us: int = INTRA_PACKET_GAP_US
    kept: int = PARSED_KEPT  # whole good packets remembered by their bytes (`_seen`), the oldest forgotten first
    counters: ParserCounters = field(default_factory=ParserCounters)
    _buf: bytearray = field(default_factory=bytearray)
    _last_us: int | None = None
    # Whole good packets already parsed, by their bytes: a bus carries the same few packets over and over (the
    # load guard's READs, a held pose's SYNC WRITE, a resting servo's status), and a Packet is immutable.
    _seen: dict[bytes, Packet] = field(default_factory=dict, repr=False, compare=False)

    def reset(self) -> None:
        self._buf.clear()
        self._last_us = None

    @property
    def pending(self) -> int:
        """Bytes held for a packet not yet complete."""
        return len(self._buf)

    def feed(self, data: bytes, now_us: int | None = None) -> list[Packet]:
        buf = self._buf
        if now_us is not None:
            if buf and self._last_us is not None and now_us - self._last_us > self.gap_us:
                self.counters.gap_timeouts += 1
                buf.clear()
            if data:
                self._last_us = now_us
        counters = self.counters
        if not buf and len(data) >= 6 and data[0] == 0xFF and data[1] == 0xFF and data[2] != 0xFF:
            # The usual case on a bus: exactly one whole, good packet per feed. Same result and counters as the
            # general hunt below, without staging the bytes in the buffer.
            seen = self._seen
            packet = seen.get(data) if type(data) is bytes else None
            if packet is not None:
                counters.packets += 1
                return [packet]
            length = data[3]
            if len(data) == length + 4 and 2 <= length <= self.max_params + 2:
                body = bytes(data[2:-1])
                if (~sum(body)) & 0xFF == data[-1]:
                    counters.packets += 1
                    packet = Packet(body[0], body[2], body[3:])
                    if type(data) is bytes:
                        if len(seen) >= self.kept:
                            del seen[next(iter(seen))]  # the oldest
                        seen[data] = packet
                    return [packet]
        buf += data
        out: list[Packet] = []
        while True:
            start = buf.find(HEADER)
            if start < 0:
                keep = 1 if buf.endswith(b"\xff") else 0
                counters.garbage_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                counters.garbage_bytes += start
                del buf[:start]
            # A run of FF: the header is the last two before a non-FF id byte (0xFF is never an id).
            if len(buf) < 3:
                break
            if buf[2] == 0xFF:
                counters.garbage_bytes += 1
                del buf[:1]
                continue
            if len(buf) < 4:
                break
            length = buf[3]
            if length < 2:
                counters.bad_length += 1
                counters.garbage_bytes += 1
                del buf[:1]
                continue
            if length > self.max_params + 2:
                counters.oversized += 1
                counters.garbage_bytes += 1
                del buf[:1]
                continue
            total = length + 4
            if len(buf) < total:
                break
            body = bytes(buf[2 : total - 1])
            good = checksum(body) == buf[total - 1]
            del buf[:total]
            if good:
                counters.packets += 1
                out.append(Packet(body[0], body[2], body[3:]))
            else:
                counters.checksum_errors += 1
                if self.keep_bad:
                    out.append(Packet(body[0], body[2], body[3:], checksum_ok=False))
        return out


