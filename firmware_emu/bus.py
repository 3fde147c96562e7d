"""The Dynamixel bus server: instruction bytes in, status bytes out, as a chain of AX-12As would answer.

Push-based like every engine here: `ServoBus.feed(bytes)` returns the reply bytes, nothing touches a port.
`LocalBusPort` wraps a bus as a ByteStream (the in-process controller↔servo wire). Policies a real AX bus leaves
open are documented in docs/firmware.md and chosen by constructor arguments:

- bad checksum: `"reply"` (default: status with bit 4, as the error bit's existence implies) or `"silent"`;
- BULK READ (0x92): `"ignore"` (default: an AX has no BULK READ and the packet is broadcast, so nothing answers)
  or `"mx"` (answer like an MX bus: each listed servo in turn);
- broadcast PING: never answered (Protocol 1.0 has no broadcast ping);
- malformed parameters (READ without two parameters, WRITE without data, PING with parameters): instruction error.

`BusFaults` turns the emulator into a deliberately faulty one (wrong checksums, echo, stray bytes) so conformance
checks can be shown to catch such a device.
"""

from __future__ import annotations

import heapq
import logging
import struct
from collections import deque
from dataclasses import dataclass, field

from bridge import dynamixel as dx
from bridge.stream import Tap
from bridge.uart import BITS_PER_BYTE
from firmware_emu import control_table as ct
from firmware_emu.servo import AX12, SLOW_UPDATE_US, Battery

log = logging.getLogger(__name__)

BAUD_TOLERANCE = 0.03  # a UART still decodes bytes within about 3 % of its own rate
# Decoded goal SYNC WRITEs a bus keeps (ServoBus._sync_write), and whole packets its parser remembers (the goal
# writes again, the guard's READs and the rest). A walk's playback sends about 1300 distinct goal rows in its first
# simulated minute and about 1400 in five (counted on arena1), so both hold a whole walk: with fewer, the oldest
# are forgotten while they are still in use, and each forgotten packet is parsed, checked and decoded again.
GOAL_WRITES_KEPT = 2048
PACKETS_KEPT = GOAL_WRITES_KEPT + 256
# Goal SYNC WRITE parameters after the address and size, by servo count: (id, goal low, goal high) per servo.
_GOAL_LAYOUTS: dict[int, struct.Struct] = {}
# One int object per goal in range, shared by every decoded goal write (a kept write then holds references only).
_GOAL_INTS = tuple(range(1024))
_GUARD_READ = bytes((ct.PRESENT_LOAD, 4))  # a READ's parameters for the load guard's block (AX12._load_block)


#: Pendulum load coefficients (N·m at 90° from 512) for `ServoBus.humanoid(gravity=True)`: a ~1.7 kg Bioloid
#: humanoid. Positive = hanging (restoring), negative = supporting (inverted pendulum). Estimates, not measurements.
HUMANOID_GRAVITY_NM = {1: 0.12, 2: 0.12, 3: 0.12, 4: 0.12, 5: 0.05, 6: 0.05,
                       9: -0.3, 10: -0.3, 11: -0.5, 12: -0.5, 13: -0.7, 14: -0.7, 15: -0.4, 16: -0.4,
                       17: -0.3, 18: -0.3}


@dataclass
class BusFaults:
    """Deliberate misbehaviour for testing conformance checkers (all off for a faithful bus)."""

    wrong_checksum: bool = False  # every reply's checksum byte is off by one
    echo: bool = False  # the instruction bytes are sent back before the reply (a half-duplex adapter bug)
    reply_to_broadcast: bool = False  # broadcast WRITEs draw a status packet
    stray_byte: bool = False  # a 0x00 after every reply


@dataclass
class BusCounters:
    instructions: int = 0
    replies: int = 0
    reply_bytes: int = 0
    broadcasts: int = 0
    checksum_errors: int = 0
    instruction_errors: int = 0
    range_errors: int = 0
    unanswered_unknown_id: int = 0
    bulk_reads_ignored: int = 0
    malformed_sync_writes: int = 0


@dataclass(slots=True)
class TimedReply:
    """A reply and when its last byte would have left a real servo (relative to the instruction's end)."""

    delay_us: int
    data: bytes


@dataclass
class ServoBus:
    servos: list[AX12]
    baud_bps: int = 1_000_000
    bad_checksum: str = "reply"
    bulk_read: str = "ignore"
    faults: BusFaults = field(default_factory=BusFaults)
    battery: Battery | None = None
    max_params: int = dx.DEFAULT_MAX_PARAMS
    counters: BusCounters = field(default_factory=BusCounters)

    def __post_init__(self) -> None:
        if self.bad_checksum not in ("reply", "silent"):
            raise ValueError(f"bad_checksum policy {self.bad_checksum!r}: expected 'reply' or 'silent'")
        if self.bulk_read not in ("ignore", "mx"):
            raise ValueError(f"bulk_read policy {self.bulk_read!r}: expected 'ignore' or 'mx'")
        self.servos = list(self.servos)
        if self.battery is not None:
            for s in self.servos:
                s.supply = self.battery
                s._update_conditions()
        self.parser = dx.PacketParser(max_params=self.max_params, keep_bad=True, kept=PACKETS_KEPT)
        # Servos asleep at rest are out of the physics step and the positions loop (`advance`, `AX12._wake`):
        # the time this bus has advanced, the servos that take the step, when each sleeper's slow update falls due
        # (time, order, servo, its sleep token), and the present positions the sleepers hold.
        self.elapsed_us = 0
        self._awake: list[AX12] = []
        self._due: list[tuple[int, int, AX12, int]] = []
        self._due_seq = 0
        self._held: list[int] = []
        self.reindex()

    @classmethod
    def humanoid(cls, count: int = 18, battery: Battery | None = None, gravity: bool = False,
                 **kwargs: object) -> ServoBus:
        """The robot's chain: IDs 1..count, all at 512, sharing one battery.

        `gravity=True` adds the body's own weight as a pendulum load (HUMANOID_GRAVITY_NM): arms hang (the load
        pulls them back to 512), legs carry the body (the load grows as a joint bends away from 512 — an
        unpowered leg folds).
        """
        bat = battery if battery is not None else Battery()
        servos = [AX12(i, supply=bat) for i in range(1, count + 1)]
        if gravity:
            for s in servos:
                s.gravity_nm = HUMANOID_GRAVITY_NM.get(s.id, 0.0)
        return cls(servos, battery=bat, **kwargs)

    # ------------------------------------------------------------------------------------------------ lookup
    def reindex(self) -> None:
        self._by_id: dict[int, list[AX12]] = {}
        for s in self.servos:
            self._by_id.setdefault(s.id, []).append(s)
        self._listeners = [s for s in self.servos if self._listening(s)]
        self._single = {i: found[0] for i, found in self._by_id.items()
                        if len(found) == 1 and self._listening(found[0])}
        self._top_id = max((s.id for s in self.servos), default=0)
        # Sleepers under this bus stay asleep (their ids cannot have changed: a table write wakes a servo); the
        # held positions are for a chain of distinct ids 1..18, the usual one, else `positions` takes every servo.
        self._awake = [s for s in self.servos if s._sleep_bus is not self]
        self._members = set(self.servos)  # by identity (AX12 keeps object identity for equality)
        self._held = [0] * 19
        self._holds = self._top_id <= 18 and len(self._by_id) == len(self.servos)
        if self._holds:
            for s in self.servos:
                if s._sleep_bus is self:
                    self._held[s.id] = s._rest_present
        # Goal SYNC WRITEs decoded to (servo, goal) pairs, by their parameter bytes (the same packet comes back
        # while a pose is held or a step replays); valid until the next reindex.
        self._goal_writes: dict[bytes, tuple[tuple[AX12, ...], tuple[int, ...]]] = {}
        self._goal_servos: dict[bytes, tuple[AX12, ...]] = {}  # by the packet's id bytes

    def _listening(self, servo: AX12) -> bool:
        return abs(servo.baud_bps - self.baud_bps) <= BAUD_TOLERANCE * self.baud_bps

    def servo(self, servo_id: int) -> AX12:
        found = self._by_id.get(servo_id)
        if not found:
            raise KeyError(f"no servo with id {servo_id} on the bus")
        return found[0]

    def positions(self) -> list[int]:
        """Present positions, index = servo id (index 0 and absent ids are 0)."""
        # Called every tick for every robot: `AX12.present_position` inlined (same rounding and clamping), and the
        # list is new each call because the body keeps it in its joint history. On the usual chain the sleepers'
        # positions are held (a sleeper's shaft does not move) and only the awake servos are visited.
        if self._holds:
            out = self._held[:]
            self._fill_positions(out, self._awake)  # one asleep there was put to rest by a step asked of it directly
            return out
        servos = self.servos
        if self._top_id <= 18:
            out = [0] * 19  # the usual chain; an id above 18 set behind the bus's back raises and takes the long way
        else:
            out = [0] * (max(max((s.id for s in servos), default=0), 18) + 1)
        try:
            self._fill_positions(out, servos)
        except IndexError:
            out = [0] * (max(max((s.id for s in servos), default=0), 18) + 1)
            self._fill_positions(out, servos)
        return out

    @staticmethod
    def _fill_positions(out: list[int], servos: list[AX12]) -> None:
        for s in servos:
            if s._asleep:  # at rest since its last physics step: the shaft has not moved
                out[s.id] = s._rest_present
                continue
            p = round(s.position)  # an int already (round of a float)
            if s.wheel_mode:
                p %= 1024
            elif p > 1023:
                p = 1023
            elif p < 0:
                p = 0
            out[s.id] = p

    # ------------------------------------------------------------------------------------------------ time
    def advance(self, dt_us: int) -> None:
        """One physics step for every servo, but an asleep one (at rest, nothing changed since: `AX12._wake`) only
        has its time counted towards the slow thermal update, exactly as its at-rest step would count it: here
        once for all sleepers (`elapsed_us`), and its slow update run on the step at which its count reaches
        SLOW_UPDATE_US. The servos step independently of each other (the supply's voltage moves only after the
        step), so the order they are stepped in does not matter."""
        now = self.elapsed_us = self.elapsed_us + dt_us
        fell = False
        for s in self._awake:
            s.advance(dt_us)
            if s._asleep:
                fell = True
        if fell:  # at rest now: out of the step, its slow update due when its count reaches SLOW_UPDATE_US
            awake = []
            held, holds = self._held, self._holds
            for s in self._awake:
                if s._asleep:
                    self._sleep(s, now)
                    if holds:
                        held[s.id] = s._rest_present
                else:
                    awake.append(s)
            self._awake = awake
        due = self._due
        while due and due[0][0] <= now:
            _, _, s, token = heapq.heappop(due)
            if s._sleep_bus is not self or s._sleep_token != token:
                continue  # woken since (the entry is stale)
            s._slow_us += now - s._slept_us
            s._slept_us = now
            s._slow(0, 0.0)  # may shut the servo down, which wakes it
            if s._sleep_bus is self:
                self._due_seq += 1
                heapq.heappush(due, (now + SLOW_UPDATE_US - s._slow_us, self._due_seq, s, token))
        if self.battery is not None:  # only a battery needs the servos' summed current
            total = 0.0
            for s in self.servos:
                total += s.current_a
            self.battery.draw(total, dt_us)

    def _sleep(self, s: AX12, now: int) -> None:
        s._sleep_bus = self
        s._slept_us = now
        s._sleep_token += 1
        self._due_seq += 1
        heapq.heappush(self._due, (now + SLOW_UPDATE_US - s._slow_us, self._due_seq, s, s._sleep_token))

    def _woken(self, s: AX12) -> None:
        """`AX12._wake` of a servo this bus kept asleep: it takes the step again from the next `advance`."""
        if s in self._members:
            self._awake.append(s)

    def reply_delay_us(self, servo: AX12, reply_len: int) -> int:
        """Return Delay Time plus the reply's own time on the wire at the bus baud rate."""
        return servo.return_delay_us + (reply_len * BITS_PER_BYTE * 1_000_000) // self.baud_bps

    # ------------------------------------------------------------------------------------------------ bytes
    def feed(self, data: bytes, now_us: int | None = None) -> bytes:
        """Bytes from the host → every reply the servos send, in order (b"" when nothing answers)."""
        return b"".join(r.data for r in self.feed_timed(data, now_us))

    def feed_timed(self, data: bytes, now_us: int | None = None) -> list[TimedReply]:
        out: list[TimedReply] = []
        for packet in self.parser.feed(data, now_us):
            out.extend(self.handle(packet))
        return out

    def handle(self, packet: dx.Packet) -> list[TimedReply]:
        """One instruction packet → the replies (in bus order). Never raises on a well-framed packet."""
        self.counters.instructions += 1
        replies = self._handle(packet)
        faults = self.faults
        if not (faults.echo or faults.wrong_checksum or faults.stray_byte):  # a faithful bus: replies as built
            if not replies:
                return replies
            if len(replies) == 1:  # a unicast instruction's status (every reply built here has bytes)
                self.counters.replies += 1
                self.counters.reply_bytes += len(replies[0].data)
                return replies
            final = [r for r in replies if r.data]
            if final:
                self.counters.replies += len(final)
                self.counters.reply_bytes += sum(len(r.data) for r in final)
            return final
        if faults.echo and replies is not None:
            replies.insert(0, TimedReply(0, packet.encode() if packet.checksum_ok else b""))
        final: list[TimedReply] = []
        for r in replies:
            data = r.data
            if faults.wrong_checksum and data:
                data = data[:-1] + bytes(((data[-1] + 1) & 0xFF,))
            if faults.stray_byte and data:
                data += b"\x00"
            if data:
                final.append(TimedReply(r.delay_us, data))
                self.counters.replies += 1
                self.counters.reply_bytes += len(data)
        return final

    def _status(self, servo: AX12, error: int, params: bytes = b"", reply_id: int | None = None,
                after_us: int = 0) -> TimedReply:
        # `dx.status` without its argument checks, which cannot fail here: a servo id is 0..253, the error byte
        # is masked as there, and no READ returns more than the 50-byte table.
        body = bytes((servo.id if reply_id is None else reply_id, len(params) + 2, error & 0x7F)) + params
        data = dx.HEADER + body + bytes(((~sum(body)) & 0xFF,))
        if error & dx.ERR_INSTRUCTION:
            self.counters.instruction_errors += 1
        if error & dx.ERR_RANGE:
            self.counters.range_errors += 1
        return TimedReply(after_us + self.reply_delay_us(servo, len(data)), data)

    def _handle(self, p: dx.Packet) -> list[TimedReply]:
        inst, params = p.code, p.params
        if p.id == dx.BROADCAST_ID:
            self.counters.broadcasts += 1
            if not p.checksum_ok:
                self.counters.checksum_errors += 1
                return []
            if inst == dx.SYNC_WRITE:  # `_broadcast`'s first case, the motion tick's packet: one call fewer
                self._sync_write(params)
                return []
            return self._broadcast(inst, params)
        if inst == dx.READ and p.checksum_ok and len(params) == 2:
            # The load guard's poll every tick: one servo, a READ changes nothing, so no reindex.
            found = self._by_id.get(p.id, ())
            if len(found) == 1 and self._listening(found[0]):
                s = found[0]
                error, data = s.read(params[0], params[1])
                return [self._status(s, error, data)] if s.status_return_level >= 1 else []
        targets = [s for s in self._by_id.get(p.id, ()) if self._listening(s)]
        if not targets:
            self.counters.unanswered_unknown_id += 1
            return []
        if not p.checksum_ok:
            self.counters.checksum_errors += 1
            if self.bad_checksum == "silent":
                return []
            return [self._status(s, s.errors | dx.ERR_CHECKSUM) for s in targets if self._answers(s, inst)]
        out: list[TimedReply] = []
        reindex = False
        for s in targets:
            old_id = s.id
            answers = self._answers(s, inst)  # the level in force when the instruction arrived
            error, data = self._execute(s, inst, params)
            if inst in (dx.WRITE, dx.FACTORY_RESET, dx.ACTION) or s.id != old_id:
                reindex = True
            if answers:
                out.append(self._status(s, error, data, reply_id=old_id))
        if reindex:
            self.reindex()
        return out

    @staticmethod
    def _answers(servo: AX12, inst: int) -> bool:
        level = servo.status_return_level
        if inst == dx.PING:
            return True
        if inst == dx.READ:
            return level >= 1
        return level >= 2

    def _execute(self, s: AX12, inst: int, params: bytes) -> tuple[int, bytes]:
        """Run one unicast instruction on one servo: (error byte, reply parameters)."""
        if inst == dx.PING:
            return (s.errors, b"") if not params else (s.errors | dx.ERR_INSTRUCTION, b"")
        if inst == dx.READ:
            if len(params) != 2:
                return s.errors | dx.ERR_INSTRUCTION, b""
            return s.read(params[0], params[1])
        if inst in (dx.WRITE, dx.REG_WRITE):
            if len(params) < 2:
                return s.errors | dx.ERR_INSTRUCTION, b""
            op = s.write if inst == dx.WRITE else s.reg_write
            return op(params[0], params[1:]), b""
        if inst == dx.ACTION:
            if params:
                return s.errors | dx.ERR_INSTRUCTION, b""
            return s.action(), b""
        if inst == dx.FACTORY_RESET:
            if params:
                return s.errors | dx.ERR_INSTRUCTION, b""
            error = s.errors
            s.factory_reset()
            return error, b""
        return s.errors | dx.ERR_INSTRUCTION, b""  # SYNC WRITE / BULK READ unicast, unknown codes

    def _broadcast(self, inst: int, params: bytes) -> list[TimedReply]:
        listeners = self._listeners
        replies: list[TimedReply] = []
        if inst == dx.SYNC_WRITE:
            self._sync_write(params)
        elif inst == dx.BULK_READ:
            if self.bulk_read == "mx":
                replies = self._bulk_read(params)
            else:
                self.counters.bulk_reads_ignored += 1
        elif inst in (dx.WRITE, dx.REG_WRITE, dx.ACTION, dx.FACTORY_RESET):
            for s in listeners:
                error, _ = self._execute(s, inst, params)
                if self.faults.reply_to_broadcast and inst == dx.WRITE:
                    replies.append(self._status(s, error))
            self.reindex()
        return replies

    def _sync_write(self, params: bytes) -> None:
        writes = self._goal_writes.get(params)
        if writes is not None and len(self._single) == len(self.servos):
            # A goal write decoded before: these bytes passed every check below then and nothing they depend on
            # has changed (a reindex forgets them), so straight to the servos' goal setter.
            for servo, goal in zip(*writes, strict=True):
                if goal != servo._goal:
                    servo._write_goal(goal)
            return
        if len(params) < 2 or params[1] == 0 or (len(params) - 2) % (params[1] + 1):
            self.counters.malformed_sync_writes += 1
            return
        addr, size = params[0], params[1]
        if addr <= ct.BAUD and addr + size > ct.ID:  # rare: ID/baud change; resolve targets before any changes
            targets = [(s, params[i + 1 : i + 1 + size]) for i in range(2, len(params), size + 1)
                       for s in self._by_id.get(params[i], ()) if self._listening(s)]
            for s, chunk in targets:
                s.write(addr, chunk)
            self.reindex()
            return
        single, by_id = self._single, self._by_id
        if addr == ct.GOAL_POSITION and size == 2 and len(single) == len(self.servos):
            # The motion tick's packet (18 goal positions every 8 ms), not decoded yet (see the top): decoded and
            # kept, then straight to each servo's goal setter.
            servos, goals = self._decode_goals(params)
            for servo, goal in zip(servos, goals, strict=True):
                if goal != servo._goal:  # the servo skips an unchanged goal anyway; this saves the call
                    servo._write_goal(goal)
            return
        for i in range(2, len(params), size + 1):
            servo = single.get(params[i])
            if servo is not None:
                servo.write(addr, params[i + 1 : i + 1 + size])
            else:
                for s in by_id.get(params[i], ()):
                    if self._listening(s):
                        s.write(addr, params[i + 1 : i + 1 + size])

    def _decode_goals(self, params: bytes) -> tuple[tuple[AX12, ...], tuple[int, ...]]:
        """A goal SYNC WRITE's (servos, goals) in packet order, ids not on the bus left out, the two tuples as long
        as each other; kept by its bytes. The servos tuple is shared by every packet to the same ids and the goals
        are references to shared ints, so a kept write costs about 200 bytes for its goals (a tuple, not an
        `array`: the goal loop every tick then takes ints as they are instead of making one per servo)."""
        single, ids = self._single, params[2::3]
        servos = self._goal_servos.get(ids)
        if servos is None:
            if len(self._goal_servos) >= GOAL_WRITES_KEPT:  # a client trying id sets, not a motion tick
                self._goal_servos.clear()
            servos = self._goal_servos[ids] = tuple(single[sid] for sid in ids if sid in single)
        if len(servos) == len(ids):  # every id on the bus (the motion tick's packet): one unpack of the goals
            layout = _GOAL_LAYOUTS.get(len(ids))
            if layout is None:
                layout = _GOAL_LAYOUTS[len(ids)] = struct.Struct("<" + "xH" * len(ids))
            raw = layout.unpack_from(params, 2)
        else:
            raw = [lo | (hi << 8) for sid, lo, hi in zip(ids, params[3::3], params[4::3], strict=True) if sid in single]
        goals = tuple([_GOAL_INTS[g] if g < 1024 else g for g in raw])
        if len(self._goal_writes) >= GOAL_WRITES_KEPT:
            del self._goal_writes[next(iter(self._goal_writes))]  # the oldest
        self._goal_writes[params] = (servos, goals)
        return servos, goals

    def _bulk_read(self, params: bytes) -> list[TimedReply]:
        """MX-style BULK READ: `00` then (length, id, address) triples; each servo answers after the previous."""
        if len(params) < 4 or params[0] != 0 or (len(params) - 1) % 3:
            self.counters.malformed_sync_writes += 1
            return []
        out: list[TimedReply] = []
        after = 0
        for i in range(1, len(params), 3):
            length, servo_id, addr = params[i], params[i + 1], params[i + 2]
            targets = [s for s in self._by_id.get(servo_id, ()) if self._listening(s)]
            if not targets:
                break  # the chain stalls: the next servo waits for a reply that never comes
            s = targets[0]
            error, data = s.read(addr, length)
            reply = self._status(s, error, data, after_us=after)
            after = reply.delay_us
            out.append(reply)
        return out


class LocalBusPort:
    """The in-process controller↔servo wire: a ByteStream whose `write` feeds the bus, `read` returns replies.

    With `clock` (anything with `now_us`) and `timing=True`, a reply only becomes readable once a real 1 Mbps bus
    would have delivered it (instruction time + Return Delay Time + reply time); otherwise replies are immediate.
    `tap(direction, data)` sees both directions ("host->bus", "bus->host").
    """

    def __init__(self, bus: ServoBus, *, clock: object | None = None, timing: bool = False,
                 tap: Tap | None = None) -> None:
        self.bus = bus
        self.clock = clock
        self.timing = timing and clock is not None
        self.tap = tap
        self.closed = False
        self._ready: deque[tuple[int, bytes]] = deque()
        self.bytes_written = 0
        self.bytes_read = 0

    def _now(self) -> int | None:
        return getattr(self.clock, "now_us", None) if self.clock is not None else None

    def write(self, data: bytes) -> int:
        if self.closed:
            raise OSError("write on a closed LocalBusPort")
        data = bytes(data)
        if self.tap is not None and data:
            self.tap("host->bus", data)
        self.bytes_written += len(data)
        now = self._now()
        replies = self.bus.feed_timed(data, now)
        if not self.timing:
            for reply in replies:
                self._ready.append((0, reply.data))
            return len(data)
        wire_us = (len(data) * BITS_PER_BYTE * 1_000_000) // self.bus.baud_bps
        for reply in replies:
            self._ready.append(((now or 0) + wire_us + reply.delay_us, reply.data))
        return len(data)

    def exchange(self, packet: bytes) -> bytes | None:
        """`write(packet)` then `read()`: the replies' bytes; None, with nothing done, when only the general path
        can say. The same `ServoBus.handle` answers (faults and all), with the same counters and byte counts,
        without the copy, the reply queue and the second call; only on an idle (no reply waiting), untapped,
        untimed port, which is where the two agree. A packet the bus's parser already knows whole (its cache) on
        an empty parser goes straight to `handle`; any other bytes go through `feed_timed` as `write` feeds them
        (with no clock, `write` passes no time either)."""
        if type(packet) is not bytes or self.closed or self.tap is not None or self.clock is not None or self._ready:
            return None
        bus = self.bus
        parser = bus.parser
        p = parser._seen.get(packet)
        if p is not None and not parser._buf:
            parser.counters.packets += 1
            replies = bus.handle(p)
        else:  # a packet not parsed before (a new goal row), or bytes joining half a packet: as `write` feeds them
            replies = bus.feed_timed(packet)
        self.bytes_written += len(packet)
        if not replies:
            return b""
        data = replies[0].data if len(replies) == 1 else b"".join(r.data for r in replies)
        self.bytes_read += len(data)
        return data

    def read_status(self, packet: bytes) -> tuple[int, int, bytes] | None:
        """`write(packet)` then `read()` of a unicast READ's one status, as (id, error, parameters) the way a
        `PacketParser` reads that status; None, with nothing done, when only the general path can say.

        The controller's load guard READs one servo every tick; here the bus's counters, the parser's count and
        both byte counts move exactly as the two calls move them, without the status bytes being built, queued
        and parsed again. Only a packet the bus's parser already knows (a whole good packet: its cache) on an
        idle, untapped, untimed port of a faithful bus, to one listening servo that answers READs, takes it."""
        if type(packet) is not bytes:
            return None
        bus = self.bus
        parser = bus.parser
        p = parser._seen.get(packet)
        if p is None or p.code != dx.READ or p.id == dx.BROADCAST_ID or len(p.params) != 2 or self.closed \
                or self.tap is not None or self.clock is not None or self._ready or parser._buf:
            return None
        faults = bus.faults
        if faults.echo or faults.wrong_checksum or faults.stray_byte:
            return None
        found = bus._by_id.get(p.id, ())
        if len(found) != 1:
            return None
        s = found[0]
        baud = bus.baud_bps
        if s.status_return_level < 1 or (s.baud_bps != baud and abs(s.baud_bps - baud) > BAUD_TOLERANCE * baud):
            return None  # not `_listening` (a servo at the bus's own rate always is)
        parser.counters.packets += 1
        counters = bus.counters
        counters.instructions += 1
        params = p.params
        if params == _GUARD_READ:  # `AX12.read(40, 4)` takes `_load_block` (the load guard's poll)
            error, data = s._errors, s._load_block()
        else:
            error, data = s.read(params[0], params[1])
        if error & dx.ERR_INSTRUCTION:
            counters.instruction_errors += 1
        if error & dx.ERR_RANGE:
            counters.range_errors += 1
        size = len(data) + 6
        counters.replies += 1
        counters.reply_bytes += size
        self.bytes_written += len(packet)
        self.bytes_read += size
        return s.id, error & 0x7F, data

    def read(self, size: int = -1) -> bytes:
        ready = self._ready
        if not ready:
            return b""
        if size < 0 and len(ready) == 1 and not self.timing:  # the one reply of the instruction just written
            data = ready.popleft()[1]
            if self.tap is not None:
                self.tap("bus->host", data)
            self.bytes_read += len(data)
            return data
        now = self._now() if self.timing else None
        out = bytearray()
        while self._ready and (size < 0 or len(out) < size):
            ready, data = self._ready[0]
            if now is not None and ready > now:
                break
            take = len(data) if size < 0 else min(len(data), size - len(out))
            out += data[:take]
            if take < len(data):
                self._ready[0] = (ready, data[take:])
            else:
                self._ready.popleft()
        if out and self.tap is not None:
            self.tap("bus->host", bytes(out))
        self.bytes_read += len(out)
        return bytes(out)

    @property
    def in_waiting(self) -> int:
        now = self._now() if self.timing else None
        return sum(len(d) for r, d in self._ready if now is None or r <= now)

    def close(self) -> None:
        self.closed = True
