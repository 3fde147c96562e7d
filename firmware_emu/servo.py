"""One AX-12A: its control table (EEPROM and RAM) and a cheap model of what its motor, gears and case do.

The table rules (ranges, Lock, EEPROM vs RAM, factory reset, shutdown) are what a Dynamixel client can see, so they
follow the e-manual; the physics only has to make Present Position/Speed/Load/Temperature/Voltage move the way a
real servo's do (a leg pushed against a wall loads up and heats, a stalled servo flags overload). Every constant
is listed and explained in docs/firmware.md. `advance()` runs 18 times per 8 ms tick for every robot, so the
common case (servo at rest within its compliance margin, nothing pushing it) is a handful of comparisons and the
slow processes (temperature, limits) are integrated every SLOW_UPDATE_US instead of every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bridge.dynamixel import (
    ERR_ANGLE,
    ERR_INSTRUCTION,
    ERR_OVERHEAT,
    ERR_OVERLOAD,
    ERR_RANGE,
    ERR_VOLTAGE,
)
from firmware_emu import control_table as ct
from firmware_emu.control_table import DEG_PER_UNIT

# Mechanics (AX-12A datasheet values at 12 V; see docs/firmware.md).
RPM_PER_SPEED_UNIT = 0.111
NO_LOAD_RPM_12V = 59.0
STALL_TORQUE_12V_NM = 1.5
UNITS_PER_S_PER_RPM = 6.0 / DEG_PER_UNIT  # 1 rpm = 6 deg/s
NO_LOAD_UNITS_S_12V = NO_LOAD_RPM_12V * UNITS_PER_S_PER_RPM
FRICTION_NM = 0.02  # torque the motor spends to keep the gear train turning
GEAR_HOLD_NM = 0.10  # static torque the 254:1 gear train holds with no drive before it back-drives
OVERLOAD_TRIGGER_US = 200_000  # demand above the torque limit for this long sets the overload bit
# Electrical and thermal.
IDLE_CURRENT_A = 0.05
STALL_CURRENT_A = 1.5
AMBIENT_C = 30.0
IDLE_RISE_C = 2.0  # electronics self-heating: an idle servo sits at 32 °C, the e-manual's example reading
STALL_RISE_C = 80.0  # steady-state rise at full stall torque (rise scales with torque squared, i.e. I²R)
THERMAL_TAU_S = 120.0
SLOW_UPDATE_US = 100_000
NOMINAL_SUPPLY_V = 12.0
_POS, _SPEED, _LOAD = ct.PRESENT_POSITION, ct.PRESENT_SPEED, ct.PRESENT_LOAD  # the two-byte live registers


class FixedSupply:
    """A bench supply: the voltage never moves (a servo on its own, or a test)."""

    def __init__(self, voltage: float = NOMINAL_SUPPLY_V) -> None:
        self.voltage = voltage


@dataclass
class Battery:
    """The robot's pack: open-circuit voltage falls with charge used, terminal voltage sags with current.

    Shared by all servos on a bus; `ServoBus.advance` calls `draw` once per tick with the servos' total current.
    """

    emf_full_v: float = 12.3
    emf_empty_v: float = 10.8
    capacity_mah: float = 1000.0
    internal_ohm: float = 0.25
    used_mah: float = 0.0
    current_a: float = 0.0

    @property
    def emf_v(self) -> float:
        frac = min(1.0, self.used_mah / self.capacity_mah)
        return self.emf_full_v - (self.emf_full_v - self.emf_empty_v) * frac

    voltage: float = 0.0  # terminal voltage, recomputed by `draw` (read by every servo every tick)

    def __post_init__(self) -> None:
        self.voltage = self._terminal()

    def _terminal(self) -> float:
        return max(0.0, self.emf_v - self.internal_ohm * self.current_a)

    def draw(self, current_a: float, dt_us: int) -> None:
        self.current_a = current_a
        self.used_mah += current_a * dt_us / 3.6e6
        self.voltage = self._terminal()


class AX12:
    """An AX-12A servo. The table API (`read`/`write`/`reg_write`/`action`/`factory_reset`) returns the error byte
    a status packet would carry; the bus server turns that into packets."""

    def __init__(self, servo_id: int = 1, *, position: int = 512, supply: object | None = None,
                 eeprom: bytes | None = None, ambient_c: float = AMBIENT_C) -> None:
        if not 0 <= servo_id <= 253:
            raise ValueError(f"servo id {servo_id} outside 0..253")
        if not 0 <= position <= 1023:
            raise ValueError(f"servo position {position} outside 0..1023")
        self.supply = supply if supply is not None else FixedSupply()
        self.table = ct.defaults()
        self.table[ct.ID] = servo_id & 0xFF
        if eeprom is not None:
            self.load_eeprom(eeprom)
        self.ambient_c = ambient_c
        self.temperature_c = ambient_c + IDLE_RISE_C
        self.position = float(position)  # continuous shaft position in position units
        self.velocity = 0.0  # units/s, CCW positive
        self.motor_torque_nm = 0.0  # what the motor delivers, CCW positive
        self.current_a = IDLE_CURRENT_A
        self._ext_nm = 0.0  # external_torque_nm: set by the world, CCW positive torque on the output shaft
        # The static loads (properties below: setting one wakes a servo at rest).
        self._posture_nm = 0.0  # posture_torque_nm: a static posture load (a knee carrying the body), same sign
        self._gravity_nm = 0.0  # gravity_nm: pendulum load -gravity_nm·sin(angle from gravity_rest) (an arm)
        self._gravity_rest = 512
        self._asleep = False
        # Asleep under a bus (`ServoBus.advance`): the bus then counts this servo's time towards its slow update
        # and `_slow_us` holds the count at bus time `_slept_us`; `_wake` settles it. None: `_slow_us` is exact.
        self._sleep_bus: object | None = None
        self._slept_us = 0
        self._sleep_token = 0
        self._rest_present = position
        self._rest_ext = 0.0
        # The Present Voltage and Present Temperature bytes of the last guard poll, with their floats (`_load_block`).
        self._volts_byte: tuple[float | None, int] = (None, 0)
        self._temperature_byte: tuple[float | None, int] = (None, 0)
        self.power_on()

    # ------------------------------------------------------------------------------------------------ loads
    # A servo at rest with nothing pushing it is "asleep": its physics step would change nothing but the time
    # towards its slow (thermal) update, so `ServoBus.advance` leaves it out of the step and out of its loops
    # altogether, and only runs the slow update when it falls due (most of a robot's servos, most ticks). Anything
    # its rest depends on wakes it (`_wake`): an external torque other than the one it fell asleep with, these
    # static loads when set, and every goal, limit, torque or shutdown change (`_refresh_cache`, `_write_goal`,
    # `_apply_shutdown`), a power cycle, and a physics step asked of it directly.
    @property
    def external_torque_nm(self) -> float:
        return self._ext_nm

    @external_torque_nm.setter
    def external_torque_nm(self, value: float) -> None:
        self._ext_nm = value
        if self._asleep and value != self._rest_ext:  # the rest's own torque again (0.0 every tick) keeps it asleep
            self._wake()

    @property
    def posture_torque_nm(self) -> float:
        return self._posture_nm

    @posture_torque_nm.setter
    def posture_torque_nm(self, value: float) -> None:
        self._posture_nm = value
        if self._asleep:
            self._wake()

    @property
    def gravity_nm(self) -> float:
        return self._gravity_nm

    @gravity_nm.setter
    def gravity_nm(self, value: float) -> None:
        self._gravity_nm = value
        if self._asleep:
            self._wake()

    @property
    def gravity_rest(self) -> int:
        return self._gravity_rest

    @gravity_rest.setter
    def gravity_rest(self, value: int) -> None:
        self._gravity_rest = value
        if self._asleep:
            self._wake()

    def _wake(self) -> None:
        """Not at rest any more (or not known to be): the next physics step runs in full. Asleep under a bus, the
        time the bus counted is added to `_slow_us` first, and the bus takes the servo back into its step."""
        self._asleep = False
        bus = self._sleep_bus
        if bus is not None:
            self._sleep_bus = None
            self._slow_us += bus.elapsed_us - self._slept_us  # type: ignore[attr-defined]
            bus._woken(self)  # type: ignore[attr-defined]

    @property
    def slow_elapsed_us(self) -> int:
        """Time counted towards the next slow update (what `_slow_us` says once settled)."""
        bus = self._sleep_bus
        return self._slow_us if bus is None else self._slow_us + bus.elapsed_us - self._slept_us  # type: ignore

    # ---------------------------------------------------------------------------------------------------- power
    def power_on(self) -> None:
        """Power cycle: RAM back to defaults, Torque Limit from Max Torque, Goal = Present Position, Lock off."""
        if self._asleep:
            self._wake()
        eeprom = bytes(self.table[: ct.EEPROM_END])
        self.table = ct.defaults()
        self.table[: ct.EEPROM_END] = eeprom
        self._put(ct.TORQUE_LIMIT, 2, self._get(ct.MAX_TORQUE, 2))
        self._put(ct.GOAL_POSITION, 2, min(1023, int(round(self.position)) % 1024))
        self._registered: tuple[int, bytes] | None = None
        self._overload_latched = False
        self._overload_us = 0
        self._slow_us = 0
        self._heat_acc = 0.0
        self._errors = 0  # persistent condition bits (voltage, overheating, overload, angle limit)
        self.velocity = 0.0
        self.motor_torque_nm = 0.0
        self._refresh_cache()
        self._update_conditions()

    def eeprom_bytes(self) -> bytes:
        """Addresses 0..23, what flash keeps across power cycles."""
        return bytes(self.table[: ct.EEPROM_END])

    def load_eeprom(self, data: bytes) -> None:
        if len(data) != ct.EEPROM_END:
            raise ValueError(f"servo EEPROM image is {len(data)} bytes, expected {ct.EEPROM_END}")
        self.table[: ct.EEPROM_END] = data
        self.table[0:3] = ct.defaults()[0:3]  # model and firmware are the chip's, not the image's
        if hasattr(self, "_errors"):
            self._refresh_cache()

    # ---------------------------------------------------------------------------------------------------- table
    def _get(self, addr: int, size: int) -> int:
        t = self.table
        return t[addr] if size == 1 else t[addr] | (t[addr + 1] << 8)

    def _put(self, addr: int, size: int, value: int) -> None:
        self.table[addr] = value & 0xFF
        if size == 2:
            self.table[addr + 1] = (value >> 8) & 0xFF

    def _refresh_cache(self) -> None:
        if self._asleep:
            self._wake()
        g = self._get
        self.id = g(ct.ID, 1)
        self.cw_limit = g(ct.CW_LIMIT, 2)
        self.ccw_limit = g(ct.CCW_LIMIT, 2)
        self.wheel_mode = self.cw_limit == 0 and self.ccw_limit == 0
        self.status_return_level = g(ct.STATUS_RETURN_LEVEL, 1)
        self.return_delay_us = 2 * g(ct.RETURN_DELAY, 1)
        self.baud_bps = ct.baud_bps(g(ct.BAUD, 1))
        self._torque_on = g(ct.TORQUE_ENABLE, 1) == 1
        self._cw_margin = g(ct.CW_MARGIN, 1)
        self._ccw_margin = g(ct.CCW_MARGIN, 1)
        self._cw_slope = max(2, g(ct.CW_SLOPE, 1))
        self._ccw_slope = max(2, g(ct.CCW_SLOPE, 1))
        self._punch_frac = g(ct.PUNCH, 2) / 1023.0
        self._torque_frac = g(ct.TORQUE_LIMIT, 2) / 1023.0
        goal = g(ct.GOAL_POSITION, 2)
        self._goal = goal  # Goal Position as the table holds it, so an unchanged goal write can be skipped
        lo, hi = min(self.cw_limit, self.ccw_limit), max(self.cw_limit, self.ccw_limit)
        self._target = float(min(max(goal, lo), hi))
        speed = g(ct.MOVING_SPEED, 2)
        self._wheel_cmd = ((speed & 1023) * -1 if speed & 1024 else (speed & 1023)) * RPM_PER_SPEED_UNIT
        mag = speed & 1023
        self._speed_cmd = mag * RPM_PER_SPEED_UNIT * UNITS_PER_S_PER_RPM if mag else math.inf
        if not self.wheel_mode and not lo <= goal <= hi:
            self._errors |= ERR_ANGLE
        else:
            self._errors &= ~ERR_ANGLE

    def snapshot(self) -> bytes:
        """The whole 50-byte table as a READ would see it now."""
        self._sync_present()
        return bytes(self.table)

    def _sync_present(self, lo: int = 0, hi: int = ct.TABLE_SIZE) -> None:
        """Write the live registers that overlap addresses lo..hi-1 into the table (each READ computes only the
        fields it returns: the load guard's 4-byte poll every tick need not compute position, speed or moving).
        The other live bytes stay stale in the table, which nothing reads without coming through here first."""
        t = self.table  # each field as `_put` stores it: low byte, then high byte
        if lo < _POS + 2 and hi > _POS:
            p = int(round(self.position))
            v = p % 1024 if self.wheel_mode else min(1023, max(0, p))
            t[_POS], t[_POS + 1] = v & 0xFF, (v >> 8) & 0xFF
        if lo < _SPEED + 2 and hi > _SPEED:
            speed_units = min(1023, int(round(abs(self.velocity) / (RPM_PER_SPEED_UNIT * UNITS_PER_S_PER_RPM))))
            v = speed_units | (1024 if self.velocity < 0 and speed_units else 0)
            t[_SPEED], t[_SPEED + 1] = v & 0xFF, (v >> 8) & 0xFF
        if lo < _LOAD + 2 and hi > _LOAD:
            stall = self._stall_nm()
            load = min(1023, int(round(abs(self.motor_torque_nm) / stall * 1023))) if stall > 0 else 0
            v = load | (1024 if self.motor_torque_nm < 0 and load else 0)
            t[_LOAD], t[_LOAD + 1] = v & 0xFF, (v >> 8) & 0xFF
        if lo <= ct.PRESENT_VOLTAGE < hi:
            t[ct.PRESENT_VOLTAGE] = min(255, int(round(self.supply.voltage * 10))) & 0xFF
        if lo <= ct.PRESENT_TEMPERATURE < hi:
            t[ct.PRESENT_TEMPERATURE] = min(255, max(0, int(round(self.temperature_c)))) & 0xFF
        if lo <= ct.REGISTERED < hi:
            t[ct.REGISTERED] = 1 if self._registered else 0
        if lo <= ct.MOVING < hi:
            t[ct.MOVING] = 1 if self.is_moving else 0

    @property
    def errors(self) -> int:
        """Condition bits a status packet carries now (voltage, angle, overheating, overload)."""
        return self._errors

    def read(self, addr: int, length: int) -> tuple[int, bytes]:
        """(error, data). Reading past address 49 is a range error with no data."""
        if length < 1 or addr + length > ct.TABLE_SIZE:
            return self._errors | ERR_RANGE, b""
        if addr == _LOAD and length == 4:  # the load guard's poll every tick: Present Load, Voltage, Temperature
            return self._errors, self._load_block()
        self._sync_present(addr, addr + length)
        return self._errors, bytes(self.table[addr : addr + length])

    def _load_block(self) -> bytes:
        """`_sync_present(40, 44)` and the four bytes it leaves at 40..43, written out: the same fields by the same
        arithmetic, without the range tests of the live registers it does not touch.

        Most polls find the motor idle (torque 0.0: a servo at rest, 73 % of a mission's polls) and the supply
        and the case where they were at the last poll, so those three cases skip their float-to-byte arithmetic:
        a torque of 0.0 (or -0.0) is a load of 0 whatever the stall (0 / stall rounds to 0, and a stall of 0 or
        less gives 0 too); the voltage and temperature bytes are kept with the float each came from and taken
        again while the float is equal (equal floats give equal bytes; a NaN is never equal and still raises)."""
        # The clamps as comparisons, not min/max calls, on the int that round() gives: the same ints.
        t = self.table
        torque = self.motor_torque_nm
        volts = self.supply.voltage
        if torque:
            stall = STALL_TORQUE_12V_NM * volts / NOMINAL_SUPPLY_V  # _stall_nm()
            if stall > 0:
                load = round(abs(torque) / stall * 1023)
                if load > 1023:
                    load = 1023
            else:
                load = 0
            v = load | (1024 if torque < 0 and load else 0)
            t[_LOAD], t[_LOAD + 1] = v & 0xFF, (v >> 8) & 0xFF
        else:
            t[_LOAD] = t[_LOAD + 1] = 0
        memo = self._volts_byte
        if volts != memo[0]:
            decivolts = round(volts * 10)
            memo = self._volts_byte = (volts, (255 if decivolts > 255 else decivolts) & 0xFF)
        t[ct.PRESENT_VOLTAGE] = memo[1]
        temperature = self.temperature_c
        memo = self._temperature_byte
        if temperature != memo[0]:
            celsius = round(temperature)
            celsius = 255 if celsius > 255 else 0 if celsius < 0 else celsius
            memo = self._temperature_byte = (temperature, celsius & 0xFF)
        t[ct.PRESENT_TEMPERATURE] = memo[1]
        return bytes(t[_LOAD : _LOAD + 4])

    def _check_write(self, addr: int, data: bytes) -> int:
        """0 if `data` may be written at `addr`, else the error bit; nothing is written on error."""
        if not data or addr + len(data) > ct.TABLE_SIZE:
            return ERR_RANGE
        locked = self.table[ct.LOCK] == 1
        image = bytearray(self.table)
        image[addr : addr + len(data)] = data
        a = addr
        while a < addr + len(data):
            reg = ct.OWNER[a]
            if reg is None or not reg.writable:
                return ERR_RANGE
            if locked and (reg.eeprom or (reg.addr == ct.LOCK and image[ct.LOCK] == 0)):
                return ERR_RANGE
            value = image[reg.addr] if reg.size == 1 else image[reg.addr] | (image[reg.addr + 1] << 8)
            hi = reg.hi
            if reg.addr == ct.MOVING_SPEED:
                wheel = image[ct.CW_LIMIT] == image[ct.CW_LIMIT + 1] == image[ct.CCW_LIMIT] \
                    == image[ct.CCW_LIMIT + 1] == 0
                hi = 2047 if wheel else 1023
            if not reg.lo <= value <= hi:
                return ERR_RANGE
            a = reg.addr + reg.size
        return 0

    def write(self, addr: int, data: bytes) -> int:
        """Apply a WRITE; returns the status error byte."""
        if addr == ct.GOAL_POSITION and len(data) == 2:
            return self._write_goal(data[0] | (data[1] << 8))
        data = bytes(data)
        err = self._check_write(addr, data)
        if err:
            return self._errors | err
        end = addr + len(data)
        touches = lambda a: addr <= a < end  # noqa: E731
        for a in (ct.CW_SLOPE, ct.CCW_SLOPE):
            if touches(a):
                data = data[: a - addr] + bytes((ct.snap_slope(data[a - addr]),)) + data[a - addr + 1 :]
        self.table[addr:end] = data
        if touches(ct.TORQUE_LIMIT) or touches(ct.TORQUE_LIMIT + 1):
            self._overload_latched = False  # writing Torque Limit is how a shutdown is acknowledged
            self._overload_us = 0
            self._errors &= ~ERR_OVERLOAD
        self._refresh_cache()
        if addr <= ct.MAX_VOLT and end > ct.TEMP_LIMIT:
            self._update_conditions()  # new limits apply at once, not at the next slow update
        self._apply_shutdown()
        return self._errors

    def _write_goal(self, goal: int) -> int:
        """Goal Position alone: the write every motion tick makes, so it skips the general table machinery."""
        if goal == self._goal:
            # The same goal again (a held pose, a joint the motion does not move): the table, the target and the
            # angle-limit bit already say what this write would make them say, since every path that changes the
            # goal or the limits recomputes them.
            return self._errors
        if goal > 1023:
            return self._errors | ERR_RANGE
        self._goal = goal
        if self._asleep:
            self._wake()
        self.table[ct.GOAL_POSITION] = goal & 0xFF
        self.table[ct.GOAL_POSITION + 1] = goal >> 8
        lo, hi = (self.cw_limit, self.ccw_limit) if self.cw_limit <= self.ccw_limit else (self.ccw_limit,
                                                                                          self.cw_limit)
        if goal < lo or goal > hi:
            self._target = float(lo if goal < lo else hi)
            if not self.wheel_mode:
                self._errors |= ERR_ANGLE
        else:
            self._target = float(goal)
            self._errors &= ~ERR_ANGLE
        return self._errors

    def reg_write(self, addr: int, data: bytes) -> int:
        """REG_WRITE: check now, hold until ACTION (a later REG_WRITE replaces the held one)."""
        err = self._check_write(addr, bytes(data))
        if err:
            return self._errors | err
        self._registered = (addr, bytes(data))
        return self._errors

    def action(self) -> int:
        if self._registered is None:
            return self._errors | ERR_INSTRUCTION
        addr, data = self._registered
        self._registered = None
        return self.write(addr, data)

    def factory_reset(self) -> None:
        """Everything back to defaults, EEPROM included (the ID becomes 1)."""
        self.table = ct.defaults()
        self._errors = 0
        self.power_on()

    # --------------------------------------------------------------------------------------- convenience API
    @property
    def present_position(self) -> int:
        if self.wheel_mode:
            return int(round(self.position)) % 1024
        return min(1023, max(0, int(round(self.position))))

    @property
    def goal_position(self) -> int:
        return self._get(ct.GOAL_POSITION, 2)

    @goal_position.setter
    def goal_position(self, value: int) -> None:
        self.write(ct.GOAL_POSITION, ct_u16(value))

    @property
    def torque_enabled(self) -> bool:
        return self._torque_on

    @property
    def torque_limit(self) -> int:
        return self._get(ct.TORQUE_LIMIT, 2)

    @property
    def present_load(self) -> int:
        self._sync_present()
        return self._get(ct.PRESENT_LOAD, 2)

    @property
    def alarm_led_on(self) -> bool:
        return bool(self.table[ct.LED]) or bool(self._errors & self.table[ct.ALARM_LED])

    @property
    def is_moving(self) -> bool:
        if self.velocity != 0.0:
            return True
        if self.wheel_mode or not self._torque_on:
            return False
        e = self._target - self.position
        return e > self._ccw_margin or -e > self._cw_margin

    # ---------------------------------------------------------------------------------------------- physics
    def _stall_nm(self) -> float:
        return STALL_TORQUE_12V_NM * self.supply.voltage / NOMINAL_SUPPLY_V

    def advance(self, dt_us: int) -> None:
        """Move the shaft and update effort, current, temperature and error conditions over `dt_us`."""
        if self._sleep_bus is not None:  # asked directly of a servo its bus keeps asleep: its time settled first
            self._wake()
        ext = self._ext_nm + self._posture_nm
        if self._gravity_nm:
            ext -= self._gravity_nm * math.sin(math.radians((self.position - self._gravity_rest) * DEG_PER_UNIT))
        drive = self._torque_on and self._torque_frac > 0.0
        wheel = self.wheel_mode
        if not wheel:
            e = self._target - self.position
            margin = self._ccw_margin if e > 0 else self._cw_margin
            if (not drive or -margin <= e <= margin) and -GEAR_HOLD_NM <= ext <= GEAR_HOLD_NM:
                # At rest: nothing drives, nothing back-drives (the common case, kept cheap).
                self.velocity = 0.0
                self.motor_torque_nm = 0.0
                self.current_a = IDLE_CURRENT_A
                self._overload_us = 0
                self._asleep = True
                self._rest_ext = self._ext_nm
                p = round(self.position)  # present_position (not wheel), the clamp as comparisons
                self._rest_present = 1023 if p > 1023 else 0 if p < 0 else p
                self._slow_us += dt_us
                if self._slow_us >= SLOW_UPDATE_US:
                    self._slow(0, 0.0)
                return
        self._asleep = False
        dt = dt_us * 1e-6
        scale = self.supply.voltage / NOMINAL_SUPPLY_V
        stall = STALL_TORQUE_12V_NM * scale
        w0 = NO_LOAD_UNITS_S_12V * scale
        old = self.position
        demand = 0.0
        if wheel:
            cmd = self._wheel_cmd * UNITS_PER_S_PER_RPM
            direction = 1.0 if cmd > 0 else -1.0
            u = self._torque_frac if drive and cmd else 0.0
            span = cmd if cmd > 0 else -cmd
            remaining = math.inf
        else:
            if e > 0:
                direction, remaining, slope = 1.0, e, self._ccw_slope
            else:
                direction, remaining, slope = -1.0, -e, self._cw_slope
            x = remaining - margin
            if drive and x > 0:
                punch = self._punch_frac
                u = punch + (1.0 - punch) * (x / slope if x < slope else 1.0)
                if u > self._torque_frac:
                    u = self._torque_frac
            else:
                u = 0.0
            span = self._speed_cmd
        pos = old
        if u > 0.0 and stall > 0.0:  # a dead supply (0 V) gives the motor no torque at all
            tmax = u * stall
            resist = FRICTION_NM - ext * direction  # torque the motor must supply along its drive direction
            demand = resist
            if resist <= tmax:
                speed = w0 * u * (1.0 - resist / tmax)
                if speed > w0:
                    speed = w0
                if speed > span:
                    speed = span
                step = speed * dt
                if step > remaining:
                    step = remaining
                pos += direction * step
                self.motor_torque_nm = direction * (resist if resist > -tmax else -tmax)
            else:
                excess = resist - tmax
                if excess > GEAR_HOLD_NM:
                    pos -= direction * w0 * (excess - GEAR_HOLD_NM) / stall * dt
                self.motor_torque_nm = direction * tmax
        else:
            self.motor_torque_nm = 0.0
            if (ext > GEAR_HOLD_NM or ext < -GEAR_HOLD_NM) and stall > 0:
                push = ext - GEAR_HOLD_NM if ext > 0 else ext + GEAR_HOLD_NM
                pos += w0 * push / stall * dt
        if wheel:
            pos %= 1024.0
            moved = pos - old
            if moved > 512:
                moved -= 1024
            elif moved < -512:
                moved += 1024
        else:
            if pos > 1023.0:
                pos = 1023.0
            elif pos < 0.0:
                pos = 0.0
            moved = pos - old
        self.position = pos
        self.velocity = moved / dt if dt > 0 else 0.0
        torque = self.motor_torque_nm
        frac = (torque if torque > 0 else -torque) / stall if stall > 0 else 0.0
        self.current_a = IDLE_CURRENT_A + STALL_CURRENT_A * frac
        # Overload: the load needs more than the torque limit allows, for long enough.
        if drive and demand > self._torque_frac * stall:
            self._overload_us += dt_us
            if self._overload_us >= OVERLOAD_TRIGGER_US and not self._overload_latched:
                self._overload_latched = True
                self._errors |= ERR_OVERLOAD
                self._apply_shutdown()
        else:
            self._overload_us = 0
        self._heat_acc += frac * frac * dt_us
        self._slow_us += dt_us
        if self._slow_us >= SLOW_UPDATE_US:
            self._slow(0, 0.0)

    def _slow(self, dt_us: int, heat: float) -> None:
        self._heat_acc += heat * dt_us
        self._slow_us += dt_us
        if self._slow_us >= SLOW_UPDATE_US:
            mean = self._heat_acc / self._slow_us
            target = self.ambient_c + IDLE_RISE_C + STALL_RISE_C * mean
            self.temperature_c += (target - self.temperature_c) * (1.0 - math.exp(-self._slow_us * 1e-6
                                                                                    / THERMAL_TAU_S))
            self._slow_us = 0
            self._heat_acc = 0.0
            self._update_conditions()

    def _update_conditions(self) -> None:
        errors = self._errors & ~(ERR_OVERHEAT | ERR_VOLTAGE)
        if self.temperature_c > self.table[ct.TEMP_LIMIT]:
            errors |= ERR_OVERHEAT
        decivolts = self.supply.voltage * 10
        if not self.table[ct.MIN_VOLT] <= decivolts <= self.table[ct.MAX_VOLT]:
            errors |= ERR_VOLTAGE
        self._errors = errors
        self._apply_shutdown()

    def _apply_shutdown(self) -> None:
        """A shutdown-class condition drops Torque Limit to 0 (until it is written again with the cause gone)."""
        if self._errors & self.table[ct.ALARM_SHUTDOWN] and self._get(ct.TORQUE_LIMIT, 2):
            self._put(ct.TORQUE_LIMIT, 2, 0)
            self._torque_frac = 0.0
            if self._asleep:
                self._wake()


def ct_u16(value: int) -> bytes:
    return bytes((value & 0xFF, (value >> 8) & 0xFF))
