"""Load checking: decide from polled Present Load and status error bytes when a servo is in trouble.

Push-based and bus-free: the controller asks `next_poll()` which servo to READ this tick (round robin, one READ of
addresses 40..43 — Present Load, Voltage, Temperature — per tick, so 18 servos are each polled every 18 ticks =
144 ms at the 8 ms tick, costing 16 bus bytes + one return delay per tick), then reports the reply with
`observe()`. An alarm is raised when

- a reply's error byte has any bit of `alarm_bits` (default overload | overheating | input voltage), or
- |Present Load| stays at or above `load_threshold` for `sustain_polls` consecutive polls of the same servo
  (default 700/1023 ≈ 1.0 N·m for 3 polls ≈ 0.43 s: a leg pushing a wall, not a step's brief peak).

What happens then (stop the motion, torque off or reduced, ALARM to the phone) is the controller's job; the guard
stays latched until `clear()` (the RECOVER command).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from bridge.dynamixel import ERR_OVERHEAT, ERR_OVERLOAD, ERR_VOLTAGE

LOAD_THRESHOLD = 700
SUSTAIN_POLLS = 3
ALARM_BITS = ERR_OVERLOAD | ERR_OVERHEAT | ERR_VOLTAGE
POLICIES = ("torque_off", "reduced")
REDUCED_TORQUE_LIMIT = 256  # the "reduced" policy's Torque Limit: enough to hold a pose, not to fight a wall


@dataclass(frozen=True)
class Alarm:
    servo_id: int
    error_bits: int
    load: int  # raw Present Load (bit 10 = CW)
    reason: str


@dataclass
class GuardCounters:
    polls: int = 0
    missing_replies: int = 0
    alarms: int = 0


@dataclass
class LoadGuard:
    servo_ids: Sequence[int] = tuple(range(1, 19))
    load_threshold: int = LOAD_THRESHOLD
    sustain_polls: int = SUSTAIN_POLLS
    alarm_bits: int = ALARM_BITS
    policy: str = "torque_off"
    enabled: bool = True
    counters: GuardCounters = field(default_factory=GuardCounters)

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"alarm policy {self.policy!r}: expected one of {POLICIES}")
        if not self.servo_ids:
            raise ValueError("load guard needs at least one servo id")
        self.servo_ids = tuple(self.servo_ids)
        self._next = 0
        self._over: dict[int, int] = {}
        self.alarm: Alarm | None = None
        self.last: dict[int, tuple[int, int, int, int]] = {}  # id -> (error, load, decivolts, temperature)

    def next_poll(self) -> int | None:
        """The servo to READ this tick (None when disabled)."""
        if not self.enabled:
            return None
        servo_id = self.servo_ids[self._next]
        self._next = (self._next + 1) % len(self.servo_ids)
        return servo_id

    def missing(self, servo_id: int) -> None:
        """No (valid) reply: counted, not an alarm — a silent servo cannot be told apart from a quiet bus here."""
        self.counters.missing_replies += 1

    def observe(self, servo_id: int, error: int, load: int, decivolts: int = 0, temperature: int = 0) -> Alarm | None:
        """One poll result; returns a new Alarm when this poll raises one (None when already latched)."""
        self.counters.polls += 1
        self.last[servo_id] = (error, load, decivolts, temperature)
        magnitude = load & 0x3FF
        if magnitude >= self.load_threshold:
            self._over[servo_id] = self._over.get(servo_id, 0) + 1
        else:
            self._over[servo_id] = 0
        if self.alarm is not None:
            return None
        reason = ""
        if error & self.alarm_bits:
            reason = f"servo {servo_id} reports error bits 0x{error:02X}"
        elif self._over[servo_id] >= self.sustain_polls:
            reason = f"servo {servo_id} load {magnitude}/1023 for {self._over[servo_id]} polls"
        if not reason:
            return None
        self.alarm = Alarm(servo_id, error, load, reason)
        self.counters.alarms += 1
        return self.alarm

    def clear(self) -> None:
        self.alarm = None
        self._over.clear()
