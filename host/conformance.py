"""Dynamixel Protocol 1.0 conformance checks, as data, and their runner.

Why checks are data: the CLI selects them (read-only by default, `--write` adds those that change settings), the
report lists them by name, and docs/tools.md can say what each one proves. Every check talks to the device through
the official dynamixel_sdk (PortHandler + PacketHandler(1.0)), the client real users have; checks about the bytes
themselves (echo, stray bytes, checksums, silence) also look at the raw reply, which the SDK would hide or
misread. A check that changes a setting restores it before it returns, and says so when it could not.
"""

from __future__ import annotations

import logging
import termios
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

from bridge import dynamixel as dx
from bridge.dynamixel import ERR_ANGLE, ERR_CHECKSUM, ERR_INSTRUCTION, ERR_RANGE
from bridge.errors import ProtocolError
from firmware_emu import control_table as ct
from firmware_emu.control_table import TABLE_SIZE

log = logging.getLogger(__name__)

# The control table's addresses under the names the checks read best with.
ADDR_MODEL, ADDR_ID, ADDR_RETURN_DELAY, ADDR_SRL = ct.MODEL, ct.ID, ct.RETURN_DELAY, ct.STATUS_RETURN_LEVEL
ADDR_CW, ADDR_CCW, ADDR_TORQUE, ADDR_LED = ct.CW_LIMIT, ct.CCW_LIMIT, ct.TORQUE_ENABLE, ct.LED
ADDR_GOAL, ADDR_REGISTERED, ADDR_LOCK = ct.GOAL_POSITION, ct.REGISTERED, ct.LOCK
UNKNOWN_INSTRUCTION = 0x07


class CheckFailed(ProtocolError):
    """Raised inside a check with what was expected and what was seen."""


@dataclass
class Result:
    check: str
    servo: int | None  # None for bus-wide checks
    status: str  # "pass", "fail", "skip"
    detail: str = ""
    writes: bool = False

    @property
    def passed(self) -> bool:
        return self.status != "fail"


class Bus:
    """The device under test: SDK port + packet handler, and raw exchanges for byte-level checks."""

    def __init__(self, port: object, latency_ms: float = 16.0, quiet_ms: float = 8.0, retries: int = 0) -> None:
        from dynamixel_sdk import PacketHandler

        self.port = port
        self.ph = PacketHandler(1.0)
        self.retries = retries  # resends of a request whose reply did not come in time (0 = strict)
        self.retried = 0
        self.timeout_s = (2 * latency_ms + 10) / 1000  # how long silence must last to count as "no reply"
        self.quiet_s = quiet_ms / 1000  # after a reply: how long to keep listening for stray bytes

    # ------------------------------------------------------------------------------------------- SDK helpers
    def sdk(self, op: Callable[..., tuple], *args: object) -> tuple:
        """`op(port, *args)` (a PacketHandler method), resent on a reply timeout up to `retries` times."""
        from dynamixel_sdk import COMM_RX_TIMEOUT

        for attempt in range(self.retries + 1):
            self.port.is_using = False
            out = op(self.port, *args)
            if out[0 if len(out) == 2 else 1] != COMM_RX_TIMEOUT:
                break
            if attempt < self.retries:
                self.retried += 1
        return out

    def result_text(self, result: int, error: int = 0) -> str:
        from dynamixel_sdk import COMM_SUCCESS

        if result != COMM_SUCCESS:
            return self.ph.getTxRxResult(result)
        return self.ph.getRxPacketError(error) if error else "ok"

    def read(self, servo_id: int, addr: int, size: int) -> int:
        from dynamixel_sdk import COMM_SUCCESS

        op = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx}[size]
        value, result, error = self.sdk(op, servo_id, addr)
        if result != COMM_SUCCESS or error & (ERR_RANGE | ERR_CHECKSUM | ERR_INSTRUCTION):
            raise CheckFailed(f"READ {addr}/{size}: {self.result_text(result, error)}")
        return value

    def write(self, servo_id: int, addr: int, size: int, value: int) -> int:
        """WRITE with its status reply; returns the error byte (CheckFailed if no valid reply)."""
        from dynamixel_sdk import COMM_SUCCESS

        op = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx}[size]
        result, error = self.sdk(op, servo_id, addr, value)
        if result != COMM_SUCCESS:
            raise CheckFailed(f"WRITE {value} at {addr}: {self.result_text(result)}")
        return error

    def write_quiet(self, servo_id: int, addr: int, data: bytes, answered: bool = True) -> None:
        """A WRITE whose reply is not judged (restoring a setting); `answered=False` at status return level < 2.
        An expected reply is still waited for, so that it cannot arrive during the next transaction."""
        self.exchange(dx.write(servo_id, addr, data), expect_reply=answered)

    # ------------------------------------------------------------------------------------------- raw bytes
    def exchange(self, packet: bytes, expect_reply: bool = False) -> bytes:
        """Send raw bytes; collect everything that comes back until `quiet_s` passes without a byte after a
        reply started, or `timeout_s` passes with none. `expect_reply`: resend (up to `retries`) on silence."""
        for attempt in range(self.retries + 1):
            reply = self._exchange_once(packet)
            if reply or not expect_reply:
                break
            if attempt < self.retries:
                self.retried += 1
        return reply

    def _exchange_once(self, packet: bytes) -> bytes:
        self.port.clearPort()
        self.port.writePort(packet)
        out = bytearray()
        start = last = time.monotonic()
        while True:
            now = time.monotonic()
            if out and now - last > self.quiet_s:
                break
            if not out and now - start > self.timeout_s:
                break
            waiting = self.port.getBytesAvailable()
            if waiting:
                out += self.port.readPort(waiting)
                last = time.monotonic()
            else:
                time.sleep(0.0005)
        return bytes(out)


# ------------------------------------------------------------------------------------------- reply parsing
def split_packets(data: bytes) -> tuple[list[bytes], bytes]:
    """Frames `FF FF ID LEN ...` cut by LEN (checksum not judged here) and the bytes that were not in any frame."""
    frames, rest = [], bytearray()
    i = 0
    while i < len(data):
        if data[i : i + 2] == b"\xff\xff" and i + 4 <= len(data) and data[i + 2] != 0xFF:
            end = i + 4 + data[i + 3]
            if end <= len(data):
                frames.append(bytes(data[i:end]))
                i = end
                continue
        rest.append(data[i])
        i += 1
    return frames, bytes(rest)


def checksum_ok(frame: bytes) -> bool:
    return len(frame) >= 6 and dx.checksum(frame[2:-1]) == frame[-1]


def hexs(data: bytes) -> str:
    return data.hex(" ").upper() if data else "nothing"


# ------------------------------------------------------------------------------------------- the checks
@dataclass(frozen=True)
class Check:
    name: str
    summary: str
    run: Callable[..., str]  # per servo: (bus, servo_id, ctx) -> detail; bus-wide: (bus, ids, ctx) -> detail
    writes: bool = False
    per_servo: bool = True


@dataclass
class Context:
    model: int = 12
    absent_id: int = 253


def _ping(bus: Bus, sid: int, ctx: Context) -> str:
    from dynamixel_sdk import COMM_SUCCESS

    model, result, error = bus.sdk(bus.ph.ping, sid)
    if result != COMM_SUCCESS or error:
        raise CheckFailed(f"ping: {bus.result_text(result, error)}")
    return f"model {model}"


def _model(bus: Bus, sid: int, ctx: Context) -> str:
    model = bus.read(sid, ADDR_MODEL, 2)
    if model != ctx.model:
        raise CheckFailed(f"model number {model}, expected {ctx.model}")
    return f"model {model}"


def _raw_read_reply(bus: Bus, sid: int) -> tuple[bytes, bytes, list[bytes], bytes]:
    packet = dx.read(sid, ADDR_MODEL, 2)
    reply = bus.exchange(packet, expect_reply=True)
    frames, rest = split_packets(reply)
    return packet, reply, frames, rest


def _reply_checksum(bus: Bus, sid: int, ctx: Context) -> str:
    _packet, reply, frames, _rest = _raw_read_reply(bus, sid)
    if not frames:
        raise CheckFailed(f"no status packet in {hexs(reply)}")
    bad = [f for f in frames if not checksum_ok(f)]
    if bad:
        raise CheckFailed(f"bad checksum in {hexs(bad[0])} (expected {dx.checksum(bad[0][2:-1]):02X})")
    return hexs(frames[-1])


def _no_echo(bus: Bus, sid: int, ctx: Context) -> str:
    packet, reply, _frames, _rest = _raw_read_reply(bus, sid)
    if packet in reply:
        raise CheckFailed(f"the instruction {hexs(packet)} came back: {hexs(reply)}")
    return "instruction not echoed"


def _one_packet(bus: Bus, sid: int, ctx: Context) -> str:
    _packet, reply, frames, rest = _raw_read_reply(bus, sid)
    if len(frames) != 1 or rest:
        raise CheckFailed(f"expected exactly one status packet, got {len(frames)} packet(s) and "
                          f"{len(rest)} stray byte(s): {hexs(reply)}")
    frame = frames[0]
    if frame[2] != sid or frame[3] != 4 or frame[4] & 0x80:
        raise CheckFailed(f"status {hexs(frame)}: want id {sid}, LEN 4, error bit 7 clear")
    return hexs(frame)


def _read_length(bus: Bus, sid: int, ctx: Context) -> str:
    from dynamixel_sdk import COMM_SUCCESS

    data, result, error = bus.sdk(bus.ph.readTxRx, sid, 0, TABLE_SIZE)
    if result != COMM_SUCCESS or error & ~0x27:
        raise CheckFailed(f"READ 0/{TABLE_SIZE}: {bus.result_text(result, error)}")
    if len(data) != TABLE_SIZE:
        raise CheckFailed(f"READ of {TABLE_SIZE} bytes returned {len(data)}")
    return f"{TABLE_SIZE} bytes"


def _read_out_of_range(bus: Bus, sid: int, ctx: Context) -> str:
    reply = bus.exchange(dx.read(sid, 40, 20), expect_reply=True)  # 40..59 passes the end of the table
    frames, _rest = split_packets(reply)
    if not frames or not checksum_ok(frames[-1]) or not frames[-1][4] & ERR_RANGE:
        raise CheckFailed(f"READ 40/20 (past address 49): want a status with the range bit, got {hexs(reply)}")
    return hexs(frames[-1])


def _unknown_instruction(bus: Bus, sid: int, ctx: Context) -> str:
    reply = bus.exchange(dx.instruction(sid, UNKNOWN_INSTRUCTION), expect_reply=True)
    frames, _rest = split_packets(reply)
    if not frames or not checksum_ok(frames[-1]) or not frames[-1][4] & ERR_INSTRUCTION:
        raise CheckFailed(f"instruction 0x07: want a status with the instruction bit, got {hexs(reply)}")
    return hexs(frames[-1])


def _bad_checksum(bus: Bus, sid: int, ctx: Context) -> str:
    good = dx.instruction(sid, dx.PING)
    reply = bus.exchange(good[:-1] + bytes(((good[-1] + 1) & 0xFF,)))
    if not reply:
        return "ignored (silent)"
    frames, _rest = split_packets(reply)
    if len(frames) == 1 and checksum_ok(frames[0]) and frames[0][4] & ERR_CHECKSUM:
        return "answered with the checksum bit"
    raise CheckFailed(f"PING with a bad checksum: want silence or the checksum bit, got {hexs(reply)}")


def _control_table_sane(bus: Bus, sid: int, ctx: Context) -> str:
    from dynamixel_sdk import COMM_SUCCESS

    data, result, error = bus.sdk(bus.ph.readTxRx, sid, 0, 19)
    if result != COMM_SUCCESS or len(data) != 19:
        raise CheckFailed(f"READ 0/19: {bus.result_text(result, error)}")
    servo_id, delay, srl = data[ADDR_ID], data[ADDR_RETURN_DELAY], data[ADDR_SRL]
    cw, ccw = data[ADDR_CW] | data[ADDR_CW + 1] << 8, data[ADDR_CCW] | data[ADDR_CCW + 1] << 8
    problems = []
    if servo_id != sid:
        problems.append(f"ID register {servo_id}")
    if delay > 254:
        problems.append(f"return delay {delay}")
    if srl > 2:
        problems.append(f"status return level {srl}")
    if cw > 1023 or ccw > 1023:
        problems.append(f"angle limits {cw}..{ccw}")
    if problems:
        raise CheckFailed("out of range: " + ", ".join(problems))
    return f"id {servo_id}, return delay {delay}, level {srl}, limits {cw}..{ccw}"


def _broadcast_silent(inst: int, params: bytes, what: str) -> Callable[..., str]:
    def run(bus: Bus, ids: list[int], ctx: Context) -> str:
        reply = bus.exchange(dx.instruction(dx.BROADCAST_ID, inst, params))
        if reply:
            raise CheckFailed(f"broadcast {what} was answered: {hexs(reply)}")
        return "no reply"

    return run


def _absent_silent(bus: Bus, ids: list[int], ctx: Context) -> str:
    if ctx.absent_id in ids:
        raise CheckFailed(f"absent id {ctx.absent_id} is one of the servos under test (choose another)")
    reply = bus.exchange(dx.instruction(ctx.absent_id, dx.PING))
    if reply:
        raise CheckFailed(f"PING to id {ctx.absent_id} (nobody) was answered: {hexs(reply)}")
    return f"id {ctx.absent_id}: no reply"


# --- checks that change settings (each restores what it changed) --------------------------------------------
def _expect_ok(bus: Bus, sid: int, addr: int, size: int, value: int) -> None:
    error = bus.write(sid, addr, size, value)
    if error & ~0x27:
        raise CheckFailed(f"WRITE {value} at {addr}: {bus.result_text(0, error)}")
    back = bus.read(sid, addr, size)
    if back != value:
        raise CheckFailed(f"wrote {value} at {addr}, read back {back}")


def _write_read_back(bus: Bus, sid: int, ctx: Context) -> str:
    old_led, old_delay = bus.read(sid, ADDR_LED, 1), bus.read(sid, ADDR_RETURN_DELAY, 1)
    try:
        _expect_ok(bus, sid, ADDR_LED, 1, 1 - old_led)
        _expect_ok(bus, sid, ADDR_RETURN_DELAY, 1, old_delay ^ 1)  # an EEPROM register too
    finally:
        bus.write_quiet(sid, ADDR_LED, bytes((old_led,)))
        bus.write_quiet(sid, ADDR_RETURN_DELAY, bytes((old_delay,)))
    if (bus.read(sid, ADDR_LED, 1), bus.read(sid, ADDR_RETURN_DELAY, 1)) != (old_led, old_delay):
        raise CheckFailed("could not restore LED / return delay")
    return f"LED and return delay written, read back, restored to {old_led} / {old_delay}"


def _write_out_of_range(bus: Bus, sid: int, ctx: Context) -> str:
    old = bus.read(sid, ADDR_RETURN_DELAY, 1)
    error = bus.write(sid, ADDR_RETURN_DELAY, 1, 255)  # 0..254
    now = bus.read(sid, ADDR_RETURN_DELAY, 1)
    if now != old:
        bus.write_quiet(sid, ADDR_RETURN_DELAY, bytes((old,)))
        raise CheckFailed(f"return delay 255 was accepted (read back {now}); restored {old}")
    if not error & ERR_RANGE:
        raise CheckFailed(f"return delay 255: want the range bit, got {bus.result_text(0, error)}")
    return "range bit, value unchanged"


def _reg_write_action(bus: Bus, sid: int, ctx: Context) -> str:
    old = bus.read(sid, ADDR_LED, 1)
    try:
        reply = bus.exchange(dx.instruction(sid, dx.REG_WRITE, bytes((ADDR_LED, 1 - old))), expect_reply=True)
        frames, _ = split_packets(reply)
        if not frames or frames[-1][4] & ~0x27:
            raise CheckFailed(f"REG_WRITE: want a clean status, got {hexs(reply)}")
        if bus.read(sid, ADDR_LED, 1) != old or bus.read(sid, ADDR_REGISTERED, 1) != 1:
            raise CheckFailed("after REG_WRITE: LED must be unchanged and Registered (44) = 1")
        reply = bus.exchange(dx.instruction(sid, dx.ACTION), expect_reply=True)
        if bus.read(sid, ADDR_LED, 1) != 1 - old or bus.read(sid, ADDR_REGISTERED, 1) != 0:
            raise CheckFailed(f"after ACTION ({hexs(reply)}): LED must be {1 - old} and Registered 0")
    finally:
        if bus.read(sid, ADDR_REGISTERED, 1):  # do not leave a write pending for someone else's ACTION
            bus.exchange(dx.instruction(sid, dx.ACTION))
        bus.write_quiet(sid, ADDR_LED, bytes((old,)))
    return "held until ACTION, then applied"


def _action_without_reg(bus: Bus, sid: int, ctx: Context) -> str:
    if bus.read(sid, ADDR_REGISTERED, 1):
        raise CheckFailed("a REG_WRITE is pending on this servo: ACTION would apply it")
    reply = bus.exchange(dx.instruction(sid, dx.ACTION), expect_reply=True)
    frames, _ = split_packets(reply)
    if not frames or not frames[-1][4] & ERR_INSTRUCTION:
        raise CheckFailed(f"ACTION with nothing registered: want the instruction bit, got {hexs(reply)}")
    return hexs(frames[-1])


def _status_return_level(bus: Bus, sid: int, ctx: Context) -> str:
    from dynamixel_sdk import COMM_SUCCESS

    old = bus.read(sid, ADDR_SRL, 1)
    led = bus.read(sid, ADDR_LED, 1)
    try:
        bus.write_quiet(sid, ADDR_SRL, b"\x01")  # answered: level 2 on arrival
        if bus.exchange(dx.write(sid, ADDR_LED, bytes((led,)))):
            raise CheckFailed("level 1: a WRITE was answered")
        if bus.read(sid, ADDR_SRL, 1) != 1:
            raise CheckFailed("level 1: READ did not answer 1")
        bus.write_quiet(sid, ADDR_SRL, b"\x00", answered=False)
        if bus.exchange(dx.read(sid, ADDR_SRL, 1)):
            raise CheckFailed("level 0: a READ was answered")
        # raw PING: the SDK's ping() also READs the model number, which level 0 does not answer
        reply = bus.exchange(dx.instruction(sid, dx.PING), expect_reply=True)
        if not split_packets(reply)[0]:
            raise CheckFailed("level 0: PING was not answered")
    finally:
        bus.write_quiet(sid, ADDR_SRL, bytes((old,)), answered=False)
    value, result, error = bus.sdk(bus.ph.read1ByteTxRx, sid, ADDR_SRL)
    if result != COMM_SUCCESS or value != old:
        raise CheckFailed(f"could not restore status return level {old}: {bus.result_text(result, error)}")
    return f"levels 1 and 0 behave; restored {old}"


def _angle_limit_error(bus: Bus, sid: int, ctx: Context) -> str:
    if bus.read(sid, ADDR_TORQUE, 1):
        return "skip: torque is on (the servo would move)"
    cw, ccw, goal = bus.read(sid, ADDR_CW, 2), bus.read(sid, ADDR_CCW, 2), bus.read(sid, ADDR_GOAL, 2)
    if cw == ccw == 0:
        return "skip: wheel mode"
    lo, hi = 400, 600
    try:
        _expect_ok(bus, sid, ADDR_CW, 2, lo)
        _expect_ok(bus, sid, ADDR_CCW, 2, hi)
        error = bus.write(sid, ADDR_GOAL, 2, hi + 100)
        if not error & ERR_ANGLE:
            raise CheckFailed(f"goal {hi + 100} outside limits {lo}..{hi}: want the angle bit, got "
                              f"{bus.result_text(0, error)}")
    finally:
        bus.write_quiet(sid, ADDR_GOAL, dx.u16(goal))
        bus.write_quiet(sid, ADDR_CW, dx.u16(cw))
        bus.write_quiet(sid, ADDR_CCW, dx.u16(ccw))
    if (bus.read(sid, ADDR_CW, 2), bus.read(sid, ADDR_CCW, 2)) != (cw, ccw):
        raise CheckFailed(f"could not restore angle limits {cw}..{ccw}")
    return f"angle bit; limits {cw}..{ccw} and goal {goal} restored"


def _broadcast_write(bus: Bus, ids: list[int], ctx: Context) -> str:
    old = {sid: bus.read(sid, ADDR_LED, 1) for sid in ids}
    try:
        reply = bus.exchange(dx.write(dx.BROADCAST_ID, ADDR_LED, b"\x01"))
        if reply:
            raise CheckFailed(f"broadcast WRITE was answered: {hexs(reply)}")
        unlit = [sid for sid in ids if bus.read(sid, ADDR_LED, 1) != 1]
        if unlit:
            raise CheckFailed(f"broadcast WRITE did not reach servo(s) {unlit}")
    finally:  # servos outside the selection heard it too: their LED goes back to off (the power-on value)
        bus.exchange(dx.write(dx.BROADCAST_ID, ADDR_LED, b"\x00"))
        for sid, value in old.items():
            if value:
                bus.write_quiet(sid, ADDR_LED, bytes((value,)))
    return f"no reply, applied on {len(ids)} servo(s)"


def _sync_write(bus: Bus, ids: list[int], ctx: Context) -> str:
    from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite

    old = {sid: bus.read(sid, ADDR_LED, 1) for sid in ids}
    try:
        group = GroupSyncWrite(bus.port, bus.ph, ADDR_LED, 1)
        for sid in ids:
            group.addParam(sid, [1 - old[sid]])
        result = group.txPacket()
        if result != COMM_SUCCESS:
            raise CheckFailed(f"SYNC WRITE: {bus.result_text(result)}")
        stray = bus.exchange(b"")  # anything answering a SYNC WRITE arrives now
        if stray:
            raise CheckFailed(f"SYNC WRITE was answered: {hexs(stray)}")
        wrong = [sid for sid in ids if bus.read(sid, ADDR_LED, 1) != 1 - old[sid]]
        if wrong:
            raise CheckFailed(f"SYNC WRITE not applied on servo(s) {wrong}")
    finally:
        for sid, value in old.items():
            bus.write_quiet(sid, ADDR_LED, bytes((value,)))
    return f"applied on {len(ids)} servo(s), no reply"


CHECKS: tuple[Check, ...] = (
    Check("ping", "PING answered without error (dynamixel_sdk ping)", _ping),
    Check("model_number", "model number (address 0) is the expected one", _model),
    Check("reply_checksum", "status packets carry a valid checksum", _reply_checksum),
    Check("no_echo", "the instruction is not echoed back", _no_echo),
    Check("one_status_packet", "a READ draws exactly one status packet and no stray bytes", _one_packet),
    Check("read_length", "READ of the whole table returns exactly 50 bytes", _read_length),
    Check("read_out_of_range", "READ past address 49 sets the range error bit", _read_out_of_range),
    Check("unknown_instruction", "an unknown instruction sets the instruction error bit", _unknown_instruction),
    Check("bad_checksum", "a bad-checksum instruction is ignored or answered with the checksum bit", _bad_checksum),
    Check("control_table_sane", "ID register matches; EEPROM values within their ranges", _control_table_sane),
    Check("broadcast_ping_silent", "broadcast PING is not answered (Protocol 1.0 has no broadcast ping)",
          _broadcast_silent(dx.PING, b"", "PING"), per_servo=False),
    Check("broadcast_read_silent", "broadcast READ is not answered", _broadcast_silent(dx.READ, b"\x00\x02", "READ"),
          per_servo=False),
    Check("absent_id_silent", "a PING to an absent id is not answered", _absent_silent, per_servo=False),
    Check("write_read_back", "WRITE (RAM and EEPROM) is answered and reads back", _write_read_back, writes=True),
    Check("write_out_of_range", "WRITE of an out-of-range value sets the range bit and changes nothing",
          _write_out_of_range, writes=True),
    Check("reg_write_action", "REG_WRITE is held (Registered = 1) until ACTION applies it", _reg_write_action,
          writes=True),
    Check("action_without_reg_write", "ACTION with nothing registered sets the instruction bit", _action_without_reg,
          writes=True),
    Check("status_return_level", "level 1 answers READ not WRITE; level 0 answers only PING", _status_return_level,
          writes=True),
    Check("angle_limit_error", "a goal outside the angle limits sets the angle limit bit", _angle_limit_error,
          writes=True),
    Check("broadcast_write_silent", "broadcast WRITE is applied and not answered", _broadcast_write, writes=True,
          per_servo=False),
    Check("sync_write", "SYNC WRITE is applied on every listed servo and not answered", _sync_write, writes=True,
          per_servo=False),
)
BY_NAME = {c.name: c for c in CHECKS}


def select_checks(write: bool = False, names: list[str] | None = None) -> list[Check]:
    if names:
        unknown = [n for n in names if n not in BY_NAME]
        if unknown:
            raise ValueError(f"unknown check(s) {unknown}; known: {', '.join(BY_NAME)}")
        chosen = [BY_NAME[n] for n in names]
        if not write and any(c.writes for c in chosen):
            raise ValueError(f"check(s) {[c.name for c in chosen if c.writes]} change settings: add --write")
        return chosen
    return [c for c in CHECKS if write or not c.writes]


# What pyserial raises when the device behind the port has gone (EIO from the pty, termios on a closed tty).
PORT_GONE = (OSError, termios.error)


def run_checks(bus: Bus, ids: list[int], checks: list[Check], ctx: Context | None = None,
               progress: Callable[[int], None] | None = None) -> list[Result]:
    """Every check on every servo (bus-wide checks once); a check's exception is its failure, never the run's."""
    ctx = ctx or Context()
    results: list[Result] = []
    for check in checks:
        targets: list[int | None] = list(ids) if check.per_servo else [None]
        for sid in targets:
            bus.port.is_using = False  # the SDK leaves its port "in use" after a transaction that raised
            try:
                detail = check.run(bus, sid, ctx) if sid is not None else check.run(bus, ids, ctx)
                status = "skip" if detail.startswith("skip:") else "pass"
            except CheckFailed as exc:
                status, detail = "fail", str(exc)
            except PORT_GONE:  # the port itself vanished: no later check can run either (the caller says so)
                raise
            except Exception as exc:  # noqa: BLE001 - a broken device must not stop the other checks
                status, detail = "fail", f"{type(exc).__name__}: {exc}"
            log.info("%s %s: %s (%s)", check.name, "bus" if sid is None else f"servo {sid}", status, detail)
            results.append(Result(check.name, sid, status, detail, check.writes))
            if progress:
                progress(1)
    return results


def report(results: list[Result], port: str, ids: list[int], write: bool) -> dict:
    failed = [r for r in results if r.status == "fail"]
    return {"port": port, "ids": ids, "write": write, "passed": not failed,
            "counts": {s: sum(r.status == s for r in results) for s in ("pass", "fail", "skip")},
            "results": [asdict(r) for r in results]}


def format_table(results: list[Result]) -> str:
    rows = [("CHECK", "SERVO", "RESULT", "DETAIL")]
    rows += [(r.check, "bus" if r.servo is None else str(r.servo), r.status.upper(), r.detail) for r in results]
    w = [max(len(row[i]) for row in rows) for i in range(3)]
    return "\n".join(f"{a:<{w[0]}}  {b:<{w[1]}}  {c:<{w[2]}}  {d}" for a, b, c, d in rows)
