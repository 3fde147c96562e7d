"""AX-12A table rules and physics."""

from __future__ import annotations

import pytest

from bridge import dynamixel as dx
from firmware_emu import control_table as ct
from firmware_emu.servo import AX12, Battery, FixedSupply

TICK = 8000


def torque_on(s: AX12) -> None:
    assert s.write(ct.TORQUE_ENABLE, b"\x01") == 0


def run(s: AX12, ticks: int) -> None:
    for _ in range(ticks):
        s.advance(TICK)


def test_every_register_reads_its_default_at_power_on() -> None:
    s = AX12(1)
    err, table = s.read(0, ct.TABLE_SIZE)
    assert err == 0
    for reg in ct.REGISTERS:
        value = int.from_bytes(table[reg.addr : reg.addr + reg.size], "little")
        if reg.default is not None:
            assert value == reg.default, reg.name
    assert s.torque_limit == 1023 and s.goal_position == 512
    assert table[ct.PRESENT_TEMPERATURE] == 32 and table[ct.PRESENT_VOLTAGE] == 120
    assert all(table[a] == 0 for a in ct.RESERVED)


def test_writes_out_of_range_read_only_reserved_are_range_errors_and_change_nothing() -> None:
    s = AX12(1)
    before = s.snapshot()
    assert s.write(ct.GOAL_POSITION, dx.u16(1024)) & dx.ERR_RANGE
    assert s.write(ct.PRESENT_POSITION, dx.u16(5)) & dx.ERR_RANGE
    assert s.write(10, b"\x01") & dx.ERR_RANGE  # reserved
    assert s.write(ct.ID, b"\xfe") & dx.ERR_RANGE
    assert s.write(ct.STATUS_RETURN_LEVEL, b"\x03") & dx.ERR_RANGE
    assert s.write(ct.PUNCH, dx.u16(31)) & dx.ERR_RANGE
    assert s.write(49, b"\x01\x02") & dx.ERR_RANGE  # runs past the table
    # A multi-register write with one bad value is refused whole.
    assert s.write(ct.TORQUE_ENABLE, bytes((1, 1, 300 & 0xFF))) == 0  # margin 44 := 44 is fine
    s2 = AX12(1)
    assert s2.write(ct.CW_MARGIN, bytes((5, 5, 32, 32)) + dx.u16(2000)) & dx.ERR_RANGE
    assert s2.read(ct.CW_MARGIN, 1)[1] == b"\x01"
    assert s.snapshot()[: ct.TORQUE_ENABLE] == before[: ct.TORQUE_ENABLE]


def test_moving_speed_range_depends_on_wheel_mode() -> None:
    s = AX12(1)
    assert s.write(ct.MOVING_SPEED, dx.u16(1500)) & dx.ERR_RANGE
    assert s.write(ct.CW_LIMIT, dx.u16(0) + dx.u16(0)) == 0
    assert s.wheel_mode
    assert s.write(ct.MOVING_SPEED, dx.u16(1500)) == 0


def test_compliance_slope_snaps_to_its_band() -> None:
    s = AX12(1)
    for written, stored in [(0, 2), (3, 2), (4, 4), (31, 16), (32, 32), (100, 64), (254, 128)]:
        assert s.write(ct.CW_SLOPE, bytes((written,))) == 0
        assert s.read(ct.CW_SLOPE, 1)[1] == bytes((stored,))


def test_lock_freezes_eeprom_until_power_cycle() -> None:
    s = AX12(1)
    assert s.write(ct.LOCK, b"\x01") == 0
    assert s.write(ct.RETURN_DELAY, b"\x05") & dx.ERR_RANGE
    assert s.write(ct.LOCK, b"\x00") & dx.ERR_RANGE
    assert s.write(ct.LED, b"\x01") == 0  # RAM stays writable
    s.power_on()
    assert s.read(ct.LOCK, 1)[1] == b"\x00"
    assert s.write(ct.RETURN_DELAY, b"\x05") == 0


def test_eeprom_survives_power_cycle_ram_does_not_and_torque_limit_reloads() -> None:
    s = AX12(7)
    s.write(ct.MAX_TORQUE, dx.u16(600))
    s.write(ct.TORQUE_LIMIT, dx.u16(100))
    s.write(ct.LED, b"\x01")
    s.power_on()
    assert s.id == 7 and s.torque_limit == 600 and s.read(ct.LED, 1)[1] == b"\x00"
    again = AX12(1, eeprom=s.eeprom_bytes())
    assert again.id == 7 and again.torque_limit == 600


def test_factory_reset_restores_everything_including_id() -> None:
    s = AX12(9)
    s.write(ct.RETURN_DELAY, b"\x00")
    s.write(ct.LED, b"\x01")
    s.factory_reset()
    assert s.id == 1 and s.return_delay_us == 500 and s.read(ct.LED, 1)[1] == b"\x00"


def test_reg_write_held_until_action_and_action_without_it_is_instruction_error() -> None:
    s = AX12(1)
    assert s.action() & dx.ERR_INSTRUCTION
    assert s.reg_write(ct.GOAL_POSITION, dx.u16(300)) == 0
    assert s.goal_position == 512 and s.read(ct.REGISTERED, 1)[1] == b"\x01"
    assert s.action() == 0
    assert s.goal_position == 300 and s.read(ct.REGISTERED, 1)[1] == b"\x00"


def test_goal_outside_angle_limits_flags_angle_error_and_stops_at_limit() -> None:
    s = AX12(1)
    s.write(ct.CW_LIMIT, dx.u16(200) + dx.u16(800))
    torque_on(s)
    assert s.write(ct.GOAL_POSITION, dx.u16(900)) & dx.ERR_ANGLE
    run(s, 200)
    assert s.present_position <= 800 and s.present_position >= 795
    assert s.write(ct.GOAL_POSITION, dx.u16(700)) & dx.ERR_ANGLE == 0


def test_moves_at_full_speed_59rpm_and_at_commanded_speed() -> None:
    s = AX12(1)
    torque_on(s)
    s.write(ct.GOAL_POSITION, dx.u16(1000))
    run(s, 25)  # 0.2 s at 59 rpm = 70.8 deg = 241 units
    assert 230 <= s.present_position - 512 <= 245
    speed = int.from_bytes(s.read(ct.PRESENT_SPEED, 2)[1], "little")
    assert 520 <= speed <= 535  # 59 rpm / 0.111
    slow = AX12(1)
    torque_on(slow)
    slow.write(ct.MOVING_SPEED, dx.u16(100))  # 11.1 rpm = 227 units/s
    slow.write(ct.GOAL_POSITION, dx.u16(200))  # moving CW
    run(slow, 50)
    assert 512 - 95 <= slow.present_position <= 512 - 86  # 0.4 s at 227 units/s
    sp = int.from_bytes(slow.read(ct.PRESENT_SPEED, 2)[1], "little")
    assert sp & 1024 and 95 <= sp & 1023 <= 105
    run(slow, 200)
    assert abs(slow.present_position - 200) <= 1 and slow.read(ct.MOVING, 1)[1] == b"\x00"


def test_larger_compliance_slope_gives_a_softer_approach() -> None:
    def ticks_to_arrive(slope: int) -> int:
        s = AX12(1)
        torque_on(s)
        s.write(ct.CW_SLOPE, bytes((slope, slope)))
        s.write(ct.GOAL_POSITION, dx.u16(700))
        for t in range(1, 1000):
            s.advance(TICK)
            if abs(s.present_position - 700) <= 1:
                return t
        return 1000

    assert ticks_to_arrive(128) > ticks_to_arrive(8)


def test_external_torque_loads_the_servo_with_direction_and_heats_it() -> None:
    s = AX12(1)
    torque_on(s)
    s.external_torque_nm = -0.75  # pushes CW; the motor answers CCW
    run(s, 50)
    load = s.present_load
    assert load < 1024 and 400 <= load <= 600  # ~0.75/1.5 of full scale
    assert s.present_position < 512  # compliance: it yields a little
    s.external_torque_nm = 0.75
    run(s, 50)
    assert s.present_load & 1024
    t0 = s.temperature_c
    run(s, 2000)
    assert s.temperature_c > t0 + 1


def test_torque_off_servo_is_back_driven_and_reports_no_load() -> None:
    s = AX12(1)
    s.external_torque_nm = 0.5
    run(s, 10)
    assert s.present_position > 512 and s.present_load == 0
    s2 = AX12(1)
    s2.external_torque_nm = 0.05  # below the gear train's holding torque
    run(s2, 10)
    assert s2.present_position == 512


def test_sustained_overload_sets_bit_shuts_down_and_torque_limit_write_recovers() -> None:
    s = AX12(1)
    torque_on(s)
    s.write(ct.TORQUE_LIMIT, dx.u16(300))  # 0.44 N·m available
    s.external_torque_nm = 1.0
    run(s, 20)  # 160 ms: not yet
    assert not s.errors & dx.ERR_OVERLOAD
    run(s, 10)
    assert s.errors & dx.ERR_OVERLOAD and s.torque_limit == 0 and s.alarm_led_on
    s.external_torque_nm = 0.0
    assert s.write(ct.TORQUE_LIMIT, dx.u16(1023)) == 0
    assert s.torque_limit == 1023 and not s.errors & dx.ERR_OVERLOAD


def test_overheating_shuts_down_and_stays_down_while_hot() -> None:
    s = AX12(1, ambient_c=80.0)
    run(s, 20)
    assert s.errors & dx.ERR_OVERHEAT and s.torque_limit == 0
    s.write(ct.TORQUE_LIMIT, dx.u16(1023))
    assert s.torque_limit == 0  # cause still there
    s.write(ct.ALARM_SHUTDOWN, b"\x00")
    assert s.write(ct.TORQUE_LIMIT, dx.u16(1023)) & dx.ERR_OVERHEAT and s.torque_limit == 1023


def test_input_voltage_error_from_supply_and_battery_sag() -> None:
    low = AX12(1, supply=FixedSupply(5.5))
    assert low.errors & dx.ERR_VOLTAGE
    bat = Battery()
    s = AX12(1, supply=bat)
    v_idle = bat.voltage
    bat.draw(4.0, 8000)
    assert bat.voltage < v_idle - 0.9
    assert int.from_bytes(s.read(ct.PRESENT_VOLTAGE, 1)[1], "little") == round(bat.voltage * 10)


def test_a_dead_supply_leaves_a_commanded_servo_limp_and_flagged() -> None:
    """0 V is what a pulled battery plug gives: the motor has no torque, so the shaft stays on its gears
    and nothing divides by the missing stall torque, whether the load helps the commanded move or holds it back."""
    for push in (0.0, 1.0, -1.0):
        s = AX12(1, supply=FixedSupply(0.0))
        assert s.write(ct.TORQUE_ENABLE, b"\x01") & dx.ERR_VOLTAGE  # taken; the status says why it will not move
        start = s.present_position
        s.write(ct.GOAL_POSITION, dx.u16(start + 300))
        s.external_torque_nm = push  # a hand pushing along the move, against it, or none
        for _ in range(5):
            s.advance(TICK)
        assert s.present_position == start and s.motor_torque_nm == 0.0
        assert s.errors & dx.ERR_VOLTAGE


def test_wheel_mode_turns_continuously_both_ways() -> None:
    s = AX12(1)
    s.write(ct.CW_LIMIT, bytes(4))
    torque_on(s)
    s.write(ct.MOVING_SPEED, dx.u16(1023))
    seen = set()
    for _ in range(150):
        s.advance(TICK)
        seen.add(s.present_position // 100)
    assert len(seen) >= 10  # wrapped around
    s.write(ct.MOVING_SPEED, dx.u16(1024 + 300))
    run(s, 5)
    assert s.velocity < 0


def test_constructor_rejects_impossible_id_and_position() -> None:
    with pytest.raises(ValueError, match="id 254"):
        AX12(254)
    with pytest.raises(ValueError, match="position 2000"):
        AX12(1, position=2000)


@pytest.mark.parametrize("bad", [b"", bytes(5)])
def test_eeprom_image_of_wrong_size_is_rejected(bad: bytes) -> None:
    with pytest.raises(ValueError, match="EEPROM image"):
        AX12(1, eeprom=bad)
