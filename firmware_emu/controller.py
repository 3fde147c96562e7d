"""The ATmega128 controller's task loop: phone messages, motion playback, load guard, flash — one tick at a time.

The host port carries two protocols at once, told apart by their first two bytes (see docs/firmware.md):
Dynamixel instruction packets (`FF FF`) are passed straight through to the servo bus and their status replies
straight back, so any Dynamixel client can talk to the servos through the controller (ROBOTIS's "toss mode");
phonelink messages (`A5 5A`, bridge/phonelink.py) are the phone's and the deploy tools' commands.

Each `tick(now_us)` (every `tick_us`): serve the host, advance playback and send its goal positions as ONE SYNC
WRITE, poll one servo for the load guard (one READ), and report MOTION_DONE / ALARM events. Until the host has
sent a phonelink message the controller is a transparent bus (no guard polls, no events): a plain Dynamixel
client on the port never sees a byte it did not ask for. The bus must be a
stream that answers synchronously (firmware_emu.bus.LocalBusPort without timing), as the controller reads a
reply right after writing its instruction.
"""

from __future__ import annotations

import logging
import struct
import zlib
from dataclasses import dataclass, field

from bridge import dynamixel as dx
from bridge import phonelink as pl
from bridge.phonelink import ErrorCode, Message, MsgType
from bridge.stream import ByteStream
from firmware_emu import control_table as ct
from firmware_emu import flash as fl
from firmware_emu.bus import LocalBusPort
from firmware_emu.load_guard import REDUCED_TORQUE_LIMIT, LoadGuard
from firmware_emu.motion.model import MotionSet
from firmware_emu.motion.playback import (
    DEFAULT_TICK_US,
    PlaybackBusyError,
    PlaybackEngine,
    SharedPlans,
    UnknownPageError,
)

log = logging.getLogger(__name__)

DEVICE_NAME = "maslam-cm5-emu"
FIRMWARE_VERSION = (1, 0)
JOINTS = tuple(range(1, 19))
FLASH_READ_MAX = 512
GUARD_READ_ADDR, GUARD_READ_LEN = ct.PRESENT_LOAD, 4  # load (2), voltage, temperature
GOAL_PACKETS_KEPT = 2048  # built goal SYNC WRITEs kept per controller (a walk's ~1400 distinct rows: bus.py)


class HostMux:
    """Splits the host byte stream into Dynamixel packets and phonelink messages (push-based, never raises).

    Framing only: a Dynamixel frame is cut by its LEN byte and handed on raw (the bus checks its checksum, so a
    bad-checksum packet still reaches a servo that answers it with the checksum bit); a phonelink frame is cut
    by its length field and checked by `MessageParser`. Bytes that start neither are garbage and counted; a frame
    left incomplete for more than 100 ms is dropped (the Dynamixel rule, applied to both).
    """

    def __init__(self, max_params: int = dx.DEFAULT_MAX_PARAMS) -> None:
        self.max_params = max_params
        self._buf = bytearray()
        self._last_us: int | None = None
        self.message_counters = pl.ParserCounters()
        self.garbage_bytes = 0
        self.gap_drops = 0

    def feed(self, data: bytes, now_us: int | None = None) -> list[tuple[str, bytes | Message]]:
        buf = self._buf
        if now_us is not None:
            if buf and self._last_us is not None and now_us - self._last_us > dx.INTRA_PACKET_GAP_US:
                self.gap_drops += 1
                buf.clear()
            if data:
                self._last_us = now_us
        buf += data
        out: list[tuple[str, bytes | Message]] = []
        while len(buf) >= 2:
            if buf[0] == 0xFF and buf[1] == 0xFF:
                if len(buf) < 4:
                    break
                if buf[2] == 0xFF or not 2 <= buf[3] <= self.max_params + 2:
                    self._drop(1)
                    continue
                total = buf[3] + 4
                if len(buf) < total:
                    break
                out.append(("dxl", bytes(buf[:total])))
                del buf[:total]
            elif buf[0] == 0xA5 and buf[1] == 0x5A:
                if len(buf) < 7:
                    break
                (length,) = struct.unpack_from("<H", buf, 5)
                if length > pl.MAX_PAYLOAD:
                    self._drop(1)
                    continue
                total = pl.OVERHEAD + length
                if len(buf) < total:
                    break
                got = pl.MessageParser(counters=self.message_counters).feed(bytes(buf[:total]))
                if got:
                    out.extend(("msg", m) for m in got)
                    del buf[:total]
                else:
                    self._drop(1)
            else:
                self._drop(1)
        if len(buf) == 1 and buf[0] not in (0xFF, 0xA5):
            self._drop(1)
        return out

    def _drop(self, n: int) -> None:
        """Drop garbage up to the next possible frame start."""
        buf = self._buf
        i = n
        while i < len(buf) and buf[i] not in (0xFF, 0xA5):
            i += 1
        self.garbage_bytes += i
        del buf[:i]


@dataclass
class ControllerCounters:
    ticks: int = 0
    sync_writes: int = 0
    bus_bytes_out: int = 0
    bus_bytes_in: int = 0
    passthrough_packets: int = 0
    messages: int = 0
    errors_sent: int = 0
    events_sent: int = 0


def empty_motion_set() -> MotionSet:
    return MotionSet(name="empty", joints=list(JOINTS), pages={})


@dataclass
class Controller:
    motion_set: MotionSet | None
    bus: ByteStream
    host: ByteStream
    tick_us: int = DEFAULT_TICK_US
    state_dir: str | None = None
    name: str = DEVICE_NAME
    guard: LoadGuard = field(default_factory=LoadGuard)
    counters: ControllerCounters = field(default_factory=ControllerCounters)
    # Planned steps shared with the other controllers of a mission (None: this controller's own).
    plans: SharedPlans | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.tick_us <= 0:
            raise ValueError(f"tick_us must be positive, got {self.tick_us}")
        self.mux = HostMux()
        self.flash = fl.FlashStore(self.state_dir)
        self._given_motion_set = self.motion_set or empty_motion_set()
        self._event_seq = 0
        self._bus_parser = dx.PacketParser()
        # Packets that never change, built once: the load guard's READ per servo; and the goal SYNC WRITEs,
        # keyed on the playback row's bytes (`boot` clears them with the engine): the same goals give the same
        # bytes, and a walk replays the same planned rows step after step.
        self._guard_reads: dict[int, bytes] = {}
        self._goal_packets: dict[bytes, bytes] = {}
        # The in-process wire does a round trip in one call: `exchange` (write + read) and `read_status` (a unicast
        # READ's status, parsed). Each declines, with None, wherever the general path could differ in a byte or a
        # counter; any other port (a subclass too, whose write or read may do more) is written and read.
        local = type(self.bus) is LocalBusPort
        self._read_status = self.bus.read_status if local else None
        self._exchange = self.bus.exchange if local else None
        self.boot()

    # ------------------------------------------------------------------------------------------------- boot
    def boot(self) -> None:
        """Power-on / REBOOT: load flash (the motion set in flash wins over the one given), reset playback."""
        report = self.flash.boot()
        motion_set = self._given_motion_set
        raw = self.flash.sections.get(fl.SECTION_MOTION)
        if raw:
            try:
                from firmware_emu.motion.project_format import parse_project

                motion_set, warnings = parse_project(fl.motion_text(raw), source=f"flash slot {report.slot}")
                for w in warnings:
                    log.info("flash motion set: %s", w)
            except (ValueError, UnicodeDecodeError) as exc:
                log.warning("flash motion set unreadable, keeping the built-in one: %s", exc)
        self.motion_set = motion_set
        self.engine = PlaybackEngine(motion_set, tick_us=self.tick_us, shared=self.plans)
        self._goal_packets = {}  # keyed on rows in this engine's joint order
        self._goal_row_layout = self._row_layout(self.engine.joint_ids)
        self.guard.clear()
        self.alarm_active = False
        self._staging = bytearray(self.flash.staged())  # staged blocks survive a reboot, like erased flash
        self._play_seq = 0
        self._torque_on = False
        self.phone_session = False  # set by the first phonelink message since boot

    # ------------------------------------------------------------------------------------------------- loop
    def tick(self, now_us: int) -> None:
        """One controller tick (call every `tick_us`)."""
        self.counters.ticks += 1
        self.poll_host(now_us)
        row = self.engine.tick_row()
        if row is not None:
            self._send_goals(row)
        if self.phone_session:
            self._poll_guard()
        engine = self.engine
        if not engine._events:  # `pop_events` with nothing to pop (most ticks: no motion ended)
            return
        for event in engine.pop_events():
            if event.kind == "done":
                self._event(pl.motion_done(self._next_event_seq(), event.page, event.result, event.steps))

    def poll_host(self, now_us: int | None = None) -> None:
        """Serve whatever the host sent (also called between ticks by a server loop, for low latency)."""
        data = self.host.read()
        if not data:
            if now_us is not None and self.mux._buf:  # nothing held: the gap rule has nothing to drop
                self.mux.feed(b"", now_us)
            return
        for kind, item in self.mux.feed(data, now_us):
            if kind == "dxl":
                self.counters.passthrough_packets += 1
                reply = self._bus_exchange(item)  # type: ignore[arg-type]
                if reply:
                    self.host.write(reply)
            else:
                self.counters.messages += 1
                self.phone_session = True
                self._handle(item)  # type: ignore[arg-type]

    # --------------------------------------------------------------------------------------------- bus I/O
    def _bus_exchange(self, packet: bytes) -> bytes:
        reply = self._exchange(packet) if self._exchange is not None else None
        if reply is None:  # no fused round trip on this port (or it declined): write, then read
            self.bus.write(packet)
            reply = self.bus.read()
        self.counters.bus_bytes_out += len(packet)
        self.counters.bus_bytes_in += len(reply)
        return reply

    def _transact(self, packet: bytes) -> dx.Packet | None:
        reply = self._bus_exchange(packet)
        got = self._bus_parser.feed(reply)
        self._bus_parser.reset()
        return got[0] if got else None

    def _send_goals(self, row) -> None:  # noqa: ANN001 - the engine's goal row (numpy uint16, joint order)
        slopes = self.engine.pop_slopes()
        if slopes:
            data = {}
            for joint, goal in zip(self.engine.joint_ids, row.tolist(), strict=True):
                slope = min(254, slopes.get(joint, 32))
                data[joint] = bytes((slope, slope)) + dx.u16(goal)
            packet = dx.sync_write(ct.CW_SLOPE, 4, data)
        else:
            packets = self._goal_packets
            key = row.tobytes()
            packet = packets.get(key)
            if packet is None:
                layout = self._goal_row_layout
                if layout is not None:
                    packet = self._goal_packet_row(layout, row.tolist())
                else:
                    packet = self._goal_packet(dict(zip(self.engine.joint_ids, row.tolist(), strict=True)))
                if len(packets) >= GOAL_PACKETS_KEPT:
                    del packets[next(iter(packets))]  # the oldest
                packets[key] = packet
        self._bus_exchange(packet)
        self.counters.sync_writes += 1

    @staticmethod
    def _row_layout(joint_ids: list[int]) -> tuple[bytes, struct.Struct, list[int]] | None:
        """What `_goal_packet_row` needs for rows in this joint order, made once per engine: the packet's head, the
        (id, goal) pairs' struct and the ids in place; None where only the dictionary path says what the packet is
        (an id repeated, which a dictionary keeps once; an id outside a byte; more joints than a packet holds)."""
        if len(set(joint_ids)) != len(joint_ids) or not all(0 <= j <= 0xFF for j in joint_ids) \
                or len(joint_ids) * 3 + 2 > 253:
            return None
        head = bytes((dx.BROADCAST_ID, len(joint_ids) * 3 + 4, dx.SYNC_WRITE, ct.GOAL_POSITION, 2))
        values = [0] * (2 * len(joint_ids))
        values[0::2] = joint_ids
        return head, struct.Struct("<" + "BH" * len(joint_ids)), values

    @staticmethod
    def _goal_packet_row(layout: tuple[bytes, struct.Struct, list[int]], goals: list[int]) -> bytes:
        """`_goal_packet(dict(zip(joint_ids, goals)))` for a playback row (goals 0..65535, the joints of
        `_row_layout`): the (id, goal low, goal high) triples packed by one struct call (4.1 -> 1.5 us a packet)."""
        head, pairs, values = layout
        values = values[:]
        values[1::2] = goals
        body = head + pairs.pack(*values)
        return dx.HEADER + body + bytes(((~sum(body)) & 0xFF,))

    def _goal_packet(self, goals: dict[int, int]) -> bytes:
        """SYNC WRITE of Goal Position (2 bytes) to every joint in `goals`: byte for byte what
        `dx.instruction(BROADCAST_ID, SYNC_WRITE, params)` builds, from one flat list and one checksum sum."""
        if len(goals) * 3 + 2 > 253:
            return dx.instruction(dx.BROADCAST_ID, dx.SYNC_WRITE, b"\x00" * 254)  # raises: too many parameters
        data = [dx.BROADCAST_ID, len(goals) * 3 + 4, dx.SYNC_WRITE, ct.GOAL_POSITION, 2]
        for joint, goal in goals.items():
            data += (joint, goal & 0xFF, goal >> 8)
        body = bytes(data)
        return dx.HEADER + body + bytes(((~sum(body)) & 0xFF,))

    def _broadcast_write(self, addr: int, data: bytes) -> None:
        self._bus_exchange(dx.write(dx.BROADCAST_ID, addr, data))

    def _poll_guard(self) -> None:
        servo_id = self.guard.next_poll()
        if servo_id is None:
            return
        packet = self._guard_reads.get(servo_id)
        if packet is None:
            packet = self._guard_reads[servo_id] = dx.read(servo_id, GUARD_READ_ADDR, GUARD_READ_LEN)
        quick = self._read_status(packet) if self._read_status is not None else None
        if quick is not None:  # the port's fused round trip: what _transact would count and parse
            reply_id, error, params = quick
            counters = self.counters
            counters.bus_bytes_out += len(packet)
            counters.bus_bytes_in += len(params) + 6
            self._bus_parser.counters.packets += 1
        else:
            reply = self._transact(packet)
            if reply is None:
                self.guard.missing(servo_id)
                return
            reply_id, error, params = reply.id, reply.error, reply.params
        if reply_id != servo_id or len(params) != GUARD_READ_LEN:
            self.guard.missing(servo_id)
            return
        load = params[0] | (params[1] << 8)
        alarm = self.guard.observe(servo_id, error, load, params[2], params[3])
        if alarm is not None:
            self._raise_alarm(alarm.servo_id, alarm.error_bits, alarm.load, alarm.reason)

    def _raise_alarm(self, servo_id: int, error_bits: int, load: int, reason: str) -> None:
        log.info("load guard alarm: %s", reason)
        self.alarm_active = True
        self.engine.halt()
        if self.guard.policy == "torque_off":
            self._broadcast_write(ct.TORQUE_ENABLE, b"\x00")
            self._torque_on = False
        else:
            self._broadcast_write(ct.TORQUE_LIMIT, dx.u16(REDUCED_TORQUE_LIMIT))
        self._event(pl.alarm(self._next_event_seq(), servo_id, error_bits, load))

    def _read_positions(self) -> dict[int, int]:
        out = {}
        for joint in self.motion_set.joints:
            reply = self._transact(dx.read(joint, ct.PRESENT_POSITION, 2))
            if reply is not None and len(reply.params) == 2:
                out[joint] = reply.params[0] | (reply.params[1] << 8)
        return out

    # --------------------------------------------------------------------------------------------- messages
    def _next_event_seq(self) -> int:
        self._event_seq = (self._event_seq + 1) & 0xFF
        return self._event_seq

    def _event(self, msg: Message) -> None:
        if not self.phone_session:  # a plain Dynamixel client must never see an unsolicited byte
            return
        self.counters.events_sent += 1
        self.host.write(msg.encode())

    def _reply(self, msg: Message) -> None:
        if msg.type == MsgType.ERROR:
            self.counters.errors_sent += 1
        self.host.write(msg.encode())

    def _error(self, req: Message, code: ErrorCode, detail: str) -> None:
        self._reply(pl.error(req.seq, req.type, code, detail))

    def _handle(self, msg: Message) -> None:
        if msg.version != pl.VERSION:
            self._error(msg, ErrorCode.BAD_VERSION, f"version {msg.version}, this controller speaks {pl.VERSION}")
            return
        handler = self._HANDLERS.get(msg.type)
        if handler is None:
            self._error(msg, ErrorCode.UNKNOWN_TYPE, f"message type 0x{msg.type:02X} is not a request")
            return
        try:
            handler(self, msg)
        except struct.error as exc:
            self._error(msg, ErrorCode.BAD_LENGTH, f"{msg.name()} payload of {len(msg.payload)} bytes: {exc}")
        except (ValueError, KeyError, OSError) as exc:  # a request the firmware cannot serve must not stop it
            log.warning("%s failed: %s", msg.name(), exc)
            self._error(msg, ErrorCode.BAD_ARGUMENT, f"{msg.name()}: {exc}"[:200])

    def _expect_len(self, msg: Message, *sizes: int) -> bool:
        if len(msg.payload) not in sizes:
            want = " or ".join(str(s) for s in sizes)
            self._error(msg, ErrorCode.BAD_LENGTH, f"{msg.name()} payload is {len(msg.payload)} bytes, expected {want}")
            return False
        return True

    def _on_hello(self, msg: Message) -> None:
        payload = struct.pack("<BBHIBB", *FIRMWARE_VERSION, fl.PAGE_SIZE, fl.SLOT_SIZE, 2, len(JOINTS))
        self._reply(Message(MsgType.IDENTITY, msg.seq, payload + self.name.encode()[:64]))

    def _on_play(self, msg: Message) -> None:
        if not self._expect_len(msg, 3):
            return
        page, count = struct.unpack("<HB", msg.payload)
        if self.alarm_active:
            servo = self.guard.alarm.servo_id if self.guard.alarm else 0
            self._error(msg, ErrorCode.ALARM_ACTIVE, f"alarm on servo {servo}: send RECOVER first")
            return
        if self.engine.busy:
            self._error(msg, ErrorCode.BUSY, f"page {self.engine.current_page} is playing: STOP or HALT first")
            return
        if page not in self.motion_set.pages:
            self._error(msg, ErrorCode.NO_SUCH_PAGE, f"page {page} is empty or not in {self.motion_set.name!r}")
            return
        try:
            self.engine.sync_positions(self._read_positions())
            self.engine.play(page, count)
        except (UnknownPageError, PlaybackBusyError, ValueError) as exc:
            self._error(msg, ErrorCode.BAD_ARGUMENT, str(exc))
            return
        if not self._torque_on:
            self._broadcast_write(ct.TORQUE_ENABLE, b"\x01")
            self._torque_on = True
        self._play_seq = msg.seq
        self._reply(pl.ack(msg.seq, msg.type))

    def _on_stop(self, msg: Message) -> None:
        if self._expect_len(msg, 0):
            self.engine.stop()
            self._reply(pl.ack(msg.seq, msg.type))

    def _on_halt(self, msg: Message) -> None:
        if self._expect_len(msg, 0):
            self.engine.halt()
            self._reply(pl.ack(msg.seq, msg.type))

    def _on_status(self, msg: Message) -> None:
        if not self._expect_len(msg, 0):
            return
        flags = (1 if self.engine.busy else 0) | (2 if self.alarm_active else 0) | (4 if self._torque_on else 0)
        alarm = self.guard.alarm
        volts = max((v[2] for v in self.guard.last.values()), default=0)
        hottest = max((v[3] for v in self.guard.last.values()), default=0)
        payload = struct.pack("<BHBBHBB", flags, self.engine.current_page or 0, alarm.servo_id if alarm else 0,
                              alarm.error_bits if alarm else 0, alarm.load if alarm else 0, volts, hottest)
        self._reply(Message(MsgType.STATUS_REPLY, msg.seq, payload))

    def _on_dxl(self, msg: Message) -> None:
        packets = dx.PacketParser().feed(msg.payload)
        if len(packets) != 1 or len(packets[0]) != len(msg.payload):
            self._error(msg, ErrorCode.BAD_ARGUMENT, "DXL payload must be exactly one valid instruction packet")
            return
        self._reply(Message(MsgType.DXL_REPLY, msg.seq, self._bus_exchange(msg.payload)))

    def _on_recover(self, msg: Message) -> None:
        if not self._expect_len(msg, 0):
            return
        self._broadcast_write(ct.TORQUE_LIMIT, dx.u16(1023))
        self._broadcast_write(ct.TORQUE_ENABLE, b"\x01")
        self._torque_on = True
        self.guard.clear()
        self.alarm_active = False
        self._reply(pl.ack(msg.seq, msg.type))

    # ------------------------------------------------------------------------------------------------ flash
    def _on_flash_erase(self, msg: Message) -> None:
        if self._expect_len(msg, 0):
            self._staging = bytearray()
            self.flash.stage_erase()
            self._reply(pl.ack(msg.seq, msg.type))

    def _on_flash_write(self, msg: Message) -> None:
        if len(msg.payload) < 5:
            self._error(msg, ErrorCode.BAD_LENGTH, "FLASH_WRITE needs offset (u32) and at least one data byte")
            return
        (offset,) = struct.unpack_from("<I", msg.payload)
        data = msg.payload[4:]
        if offset + len(data) > fl.SLOT_SIZE:
            self._error(msg, ErrorCode.FLASH, f"write of {len(data)} bytes at {offset} passes the "
                                              f"{fl.SLOT_SIZE}-byte slot")
            return
        if offset > len(self._staging):
            self._staging += b"\xff" * (offset - len(self._staging))  # erased flash reads FF
        self._staging[offset : offset + len(data)] = data
        self.flash.stage_write(offset, data)
        self._reply(pl.ack(msg.seq, msg.type))

    def _on_flash_verify(self, msg: Message) -> None:
        """Empty payload: the whole staged image; offset u32 + length u32: that range of it (so a deploy tool can
        find which blocks an interrupted deploy already wrote). The reply's length is what the range holds."""
        if not self._expect_len(msg, 0, 8):
            return
        offset, length = struct.unpack("<II", msg.payload) if msg.payload else (0, len(self._staging))
        part = bytes(self._staging[offset : offset + length])
        self._reply(Message(MsgType.VERIFY_REPLY, msg.seq, struct.pack("<II", len(part), zlib.crc32(part))))

    def _on_flash_commit(self, msg: Message) -> None:
        if not self._expect_len(msg, 0, 4):
            return
        image = bytes(self._staging)
        if len(msg.payload) == 4 and struct.unpack("<I", msg.payload)[0] != zlib.crc32(image):
            self._error(msg, ErrorCode.FLASH, "staged image CRC-32 differs from the one given to COMMIT")
            return
        if self.engine.busy:
            self._error(msg, ErrorCode.BUSY, "cannot commit flash while a motion plays")
            return
        try:
            _, sections = fl.decode_image(image, "staged image")
            motion = sections.get(fl.SECTION_MOTION)
            if motion:
                from firmware_emu.motion.project_format import parse_project

                parse_project(fl.motion_text(motion), source="staged image")
            merged = dict(self.flash.sections)
            merged.update(sections)
            self.flash.commit(merged)
        except (ValueError, UnicodeDecodeError, OSError) as exc:
            self._error(msg, ErrorCode.FLASH, str(exc)[:200])
            return
        self._staging = bytearray()
        self.flash.stage_erase()
        self._reply(pl.ack(msg.seq, msg.type))

    def _on_flash_read(self, msg: Message) -> None:
        if not self._expect_len(msg, 6):
            return
        offset, length = struct.unpack("<IH", msg.payload)
        if length > FLASH_READ_MAX:
            self._error(msg, ErrorCode.BAD_ARGUMENT, f"FLASH_READ of {length} bytes: at most {FLASH_READ_MAX}")
            return
        image = self.flash.active_image()
        self._reply(Message(MsgType.FLASH_DATA, msg.seq, struct.pack("<I", offset) + image[offset : offset + length]))

    def _on_reboot(self, msg: Message) -> None:
        if self._expect_len(msg, 0):
            self._reply(pl.ack(msg.seq, msg.type))
            self.boot()

    _HANDLERS = {
        MsgType.HELLO: _on_hello, MsgType.PLAY: _on_play, MsgType.STOP: _on_stop, MsgType.HALT: _on_halt,
        MsgType.STATUS: _on_status, MsgType.DXL: _on_dxl, MsgType.RECOVER: _on_recover,
        MsgType.FLASH_ERASE: _on_flash_erase, MsgType.FLASH_WRITE: _on_flash_write,
        MsgType.FLASH_VERIFY: _on_flash_verify, MsgType.FLASH_COMMIT: _on_flash_commit,
        MsgType.FLASH_READ: _on_flash_read, MsgType.REBOOT: _on_reboot,
    }
