"""Byte formats of the emulated radio: the emulator envelope, L2CAP basic frames and L2CAP signalling commands.

Every Zenoh payload is one envelope: who sent it to whom, a per-link sequence number (so a receiver in virtual time
can wait for exactly the message it is due to deliver), the shaped delay the sender computed, and a body. The body
of a radio envelope is a real L2CAP basic frame (Core 2.0 Vol 3 Part A §3.1: length and channel id, little
endian), and channel 0x0001 carries real signalling commands (§4). Decoders raise `FrameError` saying what is wrong
and at which byte, so malformed input from the network is counted and dropped, never a crash.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from bridge.errors import FrameError

from . import constants as c

ENVELOPE_MAGIC = b"MB"
ENVELOPE_VERSION = 1
KIND_RADIO = 0  # body is an L2CAP basic frame
KIND_DETACH = 1  # emulator control: the sender dropped the ACL link; body is the Symbian reason (int32)
_KINDS = (KIND_RADIO, KIND_DETACH)
_ENVELOPE = struct.Struct("<2sBB6s6sII")  # magic, version, kind, src, dst, seq, delay_us
ENVELOPE_HEADER_LEN = _ENVELOPE.size




# --- Bluetooth device addresses


def parse_bdaddr(text: str) -> bytes:
    """'00:11:22:33:44:55' (or without separators) -> 6 bytes, most significant first as written."""
    if not isinstance(text, str):
        raise ValueError(f"Bluetooth address {text!r}: expected a string like 00:11:22:33:44:55")
    digits = text.replace(":", "").replace("-", "")
    if len(digits) != 12:
        raise ValueError(f"Bluetooth address {text!r}: expected 12 hex digits")
    try:
        return bytes.fromhex(digits)
    except ValueError:
        raise ValueError(f"Bluetooth address {text!r}: not hexadecimal") from None


def format_bdaddr(raw: bytes) -> str:
    return ":".join(f"{b:02X}" for b in raw)


def normalize_bdaddr(text: str) -> str:
    return format_bdaddr(parse_bdaddr(text))


# --- envelope


@dataclass(frozen=True)
class Envelope:
    kind: int
    src: str  # canonical "AA:BB:..." form
    dst: str
    seq: int
    delay_us: int
    body: bytes

    def encode(self) -> bytes:
        head = _ENVELOPE.pack(
            ENVELOPE_MAGIC,
            ENVELOPE_VERSION,
            self.kind,
            parse_bdaddr(self.src),
            parse_bdaddr(self.dst),
            self.seq & 0xFFFFFFFF,
            max(0, min(self.delay_us, 0xFFFFFFFF)),
        )
        return head + self.body

    @staticmethod
    def decode(data: bytes) -> Envelope:
        if len(data) < ENVELOPE_HEADER_LEN:
            raise FrameError(f"envelope: {len(data)} bytes, header needs {ENVELOPE_HEADER_LEN}")
        magic, version, kind, src, dst, seq, delay = _ENVELOPE.unpack_from(data)
        if magic != ENVELOPE_MAGIC:
            raise FrameError(f"envelope byte 0: magic {magic!r}, expected {ENVELOPE_MAGIC!r}")
        if version != ENVELOPE_VERSION:
            raise FrameError(f"envelope byte 2: version {version}, this build speaks {ENVELOPE_VERSION}")
        if kind not in _KINDS:
            raise FrameError(f"envelope byte 3: unknown kind {kind}")
        return Envelope(kind, format_bdaddr(src), format_bdaddr(dst), seq, delay, bytes(data[ENVELOPE_HEADER_LEN:]))


def detach_body(reason: int) -> bytes:
    return struct.pack("<i", reason)


def parse_detach(body: bytes) -> int:
    if len(body) != 4:
        raise FrameError(f"detach: body of {len(body)} bytes, expected 4")
    return struct.unpack("<i", body)[0]


# --- L2CAP basic frame


def basic_frame(cid: int, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"L2CAP payload of {len(payload)} bytes exceeds the 16-bit length field")
    return struct.pack("<HH", len(payload), cid) + payload


def parse_basic_frame(data: bytes) -> tuple[int, bytes]:
    """-> (channel id, payload). The length field must match exactly: one frame per envelope."""
    if len(data) < c.BASIC_HEADER_LEN:
        raise FrameError(f"L2CAP frame: {len(data)} bytes, basic header needs {c.BASIC_HEADER_LEN}")
    length, cid = struct.unpack_from("<HH", data)
    if length != len(data) - c.BASIC_HEADER_LEN:
        raise FrameError(f"L2CAP frame: length field {length} but {len(data) - c.BASIC_HEADER_LEN} payload bytes")
    if cid == 0x0000:
        raise FrameError("L2CAP frame byte 2: channel id 0x0000 is the null identifier")
    return cid, bytes(data[c.BASIC_HEADER_LEN :])


# --- signalling commands (channel 0x0001)


@dataclass(frozen=True)
class ConnectionReq:
    ident: int
    psm: int
    scid: int


@dataclass(frozen=True)
class ConnectionRsp:
    ident: int
    dcid: int
    scid: int
    result: int
    status: int = 0


@dataclass(frozen=True)
class ConfigureReq:
    ident: int
    dcid: int
    mtu: int | None
    flags: int = 0


@dataclass(frozen=True)
class ConfigureRsp:
    ident: int
    scid: int
    result: int
    mtu: int | None = None
    flags: int = 0


@dataclass(frozen=True)
class DisconnectionReq:
    ident: int
    dcid: int
    scid: int


@dataclass(frozen=True)
class DisconnectionRsp:
    ident: int
    dcid: int
    scid: int


@dataclass(frozen=True)
class CommandReject:
    ident: int
    reason: int


SignalCommand = (
    ConnectionReq | ConnectionRsp | ConfigureReq | ConfigureRsp | DisconnectionReq | DisconnectionRsp | CommandReject
)


def _mtu_option(mtu: int | None) -> bytes:
    return b"" if mtu is None else struct.pack("<BBH", c.OPTION_MTU, 2, mtu)


def encode_command(cmd: SignalCommand) -> bytes:
    """One signalling command: code, identifier, length, data (§4)."""
    if isinstance(cmd, ConnectionReq):
        code, data = c.SIG_CONNECTION_REQ, struct.pack("<HH", cmd.psm, cmd.scid)
    elif isinstance(cmd, ConnectionRsp):
        code, data = c.SIG_CONNECTION_RSP, struct.pack("<HHHH", cmd.dcid, cmd.scid, cmd.result, cmd.status)
    elif isinstance(cmd, ConfigureReq):
        code, data = c.SIG_CONFIGURE_REQ, struct.pack("<HH", cmd.dcid, cmd.flags) + _mtu_option(cmd.mtu)
    elif isinstance(cmd, ConfigureRsp):
        code = c.SIG_CONFIGURE_RSP
        data = struct.pack("<HHH", cmd.scid, cmd.flags, cmd.result) + _mtu_option(cmd.mtu)
    elif isinstance(cmd, DisconnectionReq):
        code, data = c.SIG_DISCONNECTION_REQ, struct.pack("<HH", cmd.dcid, cmd.scid)
    elif isinstance(cmd, DisconnectionRsp):
        code, data = c.SIG_DISCONNECTION_RSP, struct.pack("<HH", cmd.dcid, cmd.scid)
    elif isinstance(cmd, CommandReject):
        code, data = c.SIG_COMMAND_REJECT, struct.pack("<H", cmd.reason)
    else:  # pragma: no cover - type error in the caller
        raise TypeError(f"not a signalling command: {cmd!r}")
    return struct.pack("<BBH", code, cmd.ident, len(data)) + data


def _parse_options(data: bytes, where: str) -> int | None:
    """Configuration options (§5): only MTU is understood; hints of other types are skipped."""
    mtu = None
    pos = 0
    while pos < len(data):
        if pos + 2 > len(data):
            raise FrameError(f"{where}: truncated option header at option byte {pos}")
        opt_type, opt_len = data[pos], data[pos + 1]
        if pos + 2 + opt_len > len(data):
            raise FrameError(f"{where}: option 0x{opt_type:02X} at option byte {pos} runs past the command")
        if opt_type & 0x7F == c.OPTION_MTU:
            if opt_len != 2:
                raise FrameError(f"{where}: MTU option length {opt_len}, expected 2")
            mtu = struct.unpack_from("<H", data, pos + 2)[0]
        pos += 2 + opt_len
    return mtu


def decode_commands(payload: bytes) -> list[SignalCommand]:
    """All commands in one signalling frame."""
    out: list[SignalCommand] = []
    pos = 0
    while pos < len(payload):
        if pos + 4 > len(payload):
            raise FrameError(f"signalling: truncated command header at byte {pos}")
        code, ident, length = struct.unpack_from("<BBH", payload, pos)
        data = payload[pos + 4 : pos + 4 + length]
        where = f"signalling command 0x{code:02X} at byte {pos}"
        if len(data) != length:
            raise FrameError(f"{where}: length {length} but only {len(data)} bytes follow")
        if ident == 0:
            raise FrameError(f"{where}: identifier 0x00 is not allowed")

        def need(n: int, data: bytes = data, where: str = where) -> None:
            if len(data) < n:
                raise FrameError(f"{where}: {len(data)} data bytes, needs {n}")

        if code == c.SIG_CONNECTION_REQ:
            need(4)
            out.append(ConnectionReq(ident, *struct.unpack_from("<HH", data)))
        elif code == c.SIG_CONNECTION_RSP:
            need(8)
            out.append(ConnectionRsp(ident, *struct.unpack_from("<HHHH", data)))
        elif code == c.SIG_CONFIGURE_REQ:
            need(4)
            dcid, flags = struct.unpack_from("<HH", data)
            out.append(ConfigureReq(ident, dcid, _parse_options(data[4:], where), flags))
        elif code == c.SIG_CONFIGURE_RSP:
            need(6)
            scid, flags, result = struct.unpack_from("<HHH", data)
            out.append(ConfigureRsp(ident, scid, result, _parse_options(data[6:], where), flags))
        elif code == c.SIG_DISCONNECTION_REQ:
            need(4)
            out.append(DisconnectionReq(ident, *struct.unpack_from("<HH", data)))
        elif code == c.SIG_DISCONNECTION_RSP:
            need(4)
            out.append(DisconnectionRsp(ident, *struct.unpack_from("<HH", data)))
        elif code == c.SIG_COMMAND_REJECT:
            need(2)
            out.append(CommandReject(ident, struct.unpack_from("<H", data)[0]))
        else:
            raise FrameError(f"{where}: unknown command code")
        pos += 4 + length
    return out
