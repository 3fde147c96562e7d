"""The AX-12A control table as data: one row per register, so the servo, the bus and the tests share one truth.

Source: ../shared/reference/dynamixel-ax12.md (ROBOTIS e-manual, AX-12A). Addresses not listed (10, 19..23, 45)
are reserved: they read as 0 and cannot be written. Value ranges are the e-manual's; where the e-manual gives a
unit or a rule rather than a range, the range chosen here is noted on the row.
"""

from __future__ import annotations

from dataclasses import dataclass

TABLE_SIZE = 50  # addresses 0..49
MODEL_NUMBER = 12
FIRMWARE_VERSION = 24  # an AX-12A firmware revision seen in the field; any value is legal here
DEG_PER_UNIT = 300.0 / 1023.0  # position units: 300 degrees over 0..1023, about 0.29 deg per unit


@dataclass(frozen=True)
class Register:
    addr: int
    size: int
    name: str
    writable: bool
    eeprom: bool
    default: int | None  # None: set at power-on from the state (e.g. Goal Position = Present Position)
    lo: int = 0
    hi: int = 0


def _r(addr: int, size: int, name: str, access: str, eeprom: bool, default: int | None, lo: int = 0,
       hi: int | None = None) -> Register:
    if hi is None:
        hi = (1 << (8 * size)) - 1 if access == "R" else 0xFF
    return Register(addr, size, name, access == "RW", eeprom, default, lo, hi)


REGISTERS: tuple[Register, ...] = (
    _r(0, 2, "model_number", "R", True, MODEL_NUMBER),
    _r(2, 1, "firmware_version", "R", True, FIRMWARE_VERSION),
    _r(3, 1, "id", "RW", True, 1, 0, 253),
    _r(4, 1, "baud_rate", "RW", True, 1, 0, 254),
    _r(5, 1, "return_delay_time", "RW", True, 250, 0, 254),
    _r(6, 2, "cw_angle_limit", "RW", True, 0, 0, 1023),
    _r(8, 2, "ccw_angle_limit", "RW", True, 1023, 0, 1023),
    _r(11, 1, "temperature_limit", "RW", True, 70, 0, 150),  # e-manual: do not change; 150 °C is the sensor top
    _r(12, 1, "min_voltage_limit", "RW", True, 60, 50, 250),  # 5.0 .. 25.0 V
    _r(13, 1, "max_voltage_limit", "RW", True, 140, 50, 250),
    _r(14, 2, "max_torque", "RW", True, 1023, 0, 1023),
    _r(16, 1, "status_return_level", "RW", True, 2, 0, 2),
    _r(17, 1, "alarm_led", "RW", True, 0x24, 0, 0x7F),
    _r(18, 1, "alarm_shutdown", "RW", True, 0x24, 0, 0x7F),
    _r(24, 1, "torque_enable", "RW", False, 0, 0, 1),
    _r(25, 1, "led", "RW", False, 0, 0, 1),
    _r(26, 1, "cw_compliance_margin", "RW", False, 1, 0, 255),
    _r(27, 1, "ccw_compliance_margin", "RW", False, 1, 0, 255),
    _r(28, 1, "cw_compliance_slope", "RW", False, 32, 0, 254),
    _r(29, 1, "ccw_compliance_slope", "RW", False, 32, 0, 254),
    _r(30, 2, "goal_position", "RW", False, None, 0, 1023),
    _r(32, 2, "moving_speed", "RW", False, 0, 0, 2047),  # joint mode 0..1023; wheel mode bit 10 = CW
    _r(34, 2, "torque_limit", "RW", False, None, 0, 1023),  # = Max Torque at power-on
    _r(36, 2, "present_position", "R", False, None),
    _r(38, 2, "present_speed", "R", False, 0),
    _r(40, 2, "present_load", "R", False, 0),
    _r(42, 1, "present_voltage", "R", False, None),
    _r(43, 1, "present_temperature", "R", False, None),
    _r(44, 1, "registered", "R", False, 0),
    _r(46, 1, "moving", "R", False, 0),
    _r(47, 1, "lock", "RW", False, 0, 0, 1),
    _r(48, 2, "punch", "RW", False, 32, 32, 1023),
)

BY_NAME: dict[str, Register] = {r.name: r for r in REGISTERS}
BY_ADDR: dict[int, Register] = {r.addr: r for r in REGISTERS}
#: For every address 0..49: the register that covers it (None = reserved).
OWNER: tuple[Register | None, ...] = tuple(
    next((r for r in REGISTERS if r.addr <= a < r.addr + r.size), None) for a in range(TABLE_SIZE)
)
EEPROM_END = 24  # addresses below are EEPROM (Lock protects them)
RESERVED = tuple(a for a in range(TABLE_SIZE) if OWNER[a] is None)

# Addresses, named for readers of servo.py and bus.py.
MODEL, FW, ID, BAUD, RETURN_DELAY = 0, 2, 3, 4, 5
CW_LIMIT, CCW_LIMIT, TEMP_LIMIT, MIN_VOLT, MAX_VOLT, MAX_TORQUE = 6, 8, 11, 12, 13, 14
STATUS_RETURN_LEVEL, ALARM_LED, ALARM_SHUTDOWN = 16, 17, 18
TORQUE_ENABLE, LED, CW_MARGIN, CCW_MARGIN, CW_SLOPE, CCW_SLOPE = 24, 25, 26, 27, 28, 29
GOAL_POSITION, MOVING_SPEED, TORQUE_LIMIT, PRESENT_POSITION, PRESENT_SPEED, PRESENT_LOAD = 30, 32, 34, 36, 38, 40
PRESENT_VOLTAGE, PRESENT_TEMPERATURE, REGISTERED, MOVING, LOCK, PUNCH = 42, 43, 44, 46, 47, 48

#: Compliance slope levels: a written slope is snapped to the representative of its band (e-manual table:
#: 0..3 -> 2, 4..7 -> 4, 8..15 -> 8, 16..31 -> 16, 32..63 -> 32, 64..127 -> 64, 128..254 -> 128).
SLOPE_STEPS = (2, 4, 8, 16, 32, 64, 128)


def snap_slope(value: int) -> int:
    """The representative slope of the band `value` falls in."""
    if value < 4:
        return 2
    rep = 4
    while rep * 2 <= value and rep < 128:
        rep *= 2
    return rep


def baud_bps(value: int) -> int:
    """Baud Rate register → bits per second (2 000 000 / (value + 1))."""
    return 2_000_000 // (value + 1)


def defaults() -> bytearray:
    """A 50-byte table with every fixed default filled in (power-on-computed registers left 0)."""
    table = bytearray(TABLE_SIZE)
    for reg in REGISTERS:
        if reg.default is not None:
            table[reg.addr : reg.addr + reg.size] = reg.default.to_bytes(reg.size, "little")
    return table
