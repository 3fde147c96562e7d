"""ServoBus: instruction handling, broadcast and status-return rules, policies, faults, LocalBusPort timing."""

from __future__ import annotations

import pytest

from bridge import dynamixel as dx
from firmware_emu import control_table as ct
from firmware_emu.bus import BusFaults, LocalBusPort, ServoBus


def parse(data: bytes) -> list[dx.Packet]:
    return dx.PacketParser().feed(data)


@pytest.fixture
def bus() -> ServoBus:
    return ServoBus.humanoid()


def test_manual_example_exchanges(bus: ServoBus) -> None:
    cases = [
        ("FF FF 01 02 01 FB", "FF FF 01 02 00 FC"),
        ("FF FF 01 04 02 2B 01 CC", "FF FF 01 03 00 20 DB"),
        ("FF FF 01 05 04 1E F4 01 E2", "FF FF 01 02 00 FC"),
        ("FF FF FE 02 05 FA", ""),
        ("FF FF 01 04 02 00 02 F6", "FF FF 01 04 00 0C 00 EE"),
        ("FF FF 01 02 07 F5", "FF FF 01 02 40 BC"),
    ]
    for sent, reply in cases:
        assert bus.feed(bytes.fromhex(sent)) == bytes.fromhex(reply), sent
    assert bus.servo(1).goal_position == 500


def test_broadcast_instructions_never_answered(bus: ServoBus) -> None:
    assert bus.feed(dx.write(dx.BROADCAST_ID, ct.LED, b"\x01")) == b""
    assert all(bus.servo(i).read(ct.LED, 1)[1] == b"\x01" for i in range(1, 19))
    for pkt in (dx.instruction(0xFE, dx.PING), dx.read(0xFE, 0, 2), dx.instruction(0xFE, dx.ACTION),
                dx.instruction(0xFE, dx.REG_WRITE, b"\x19\x00")):
        assert bus.feed(pkt) == b""


def test_broadcast_factory_reset_makes_every_servo_id_1_silently(bus: ServoBus) -> None:
    bus.feed(dx.write(0xFE, ct.RETURN_DELAY, b"\x00"))
    assert bus.feed(dx.instruction(0xFE, dx.FACTORY_RESET)) == b""
    assert {s.id for s in bus.servos} == {1} and all(s.return_delay_us == 500 for s in bus.servos)


def test_status_return_levels(bus: ServoBus) -> None:
    ping, rd, wr = dx.instruction(2, dx.PING), dx.read(2, 36, 2), dx.write(2, ct.LED, b"\x01")
    for level, answered in [(0, (True, False, False)), (1, (True, True, False)), (2, (True, True, True))]:
        bus.servo(2).write(ct.STATUS_RETURN_LEVEL, bytes((level,)))
        assert tuple(bool(bus.feed(p)) for p in (ping, rd, wr)) == answered, level


def test_sync_write_reaches_all_18_and_is_silent(bus: ServoBus) -> None:
    pkt = dx.sync_write(ct.GOAL_POSITION, 4, {i: dx.u16(100 + i) + dx.u16(200) for i in range(1, 19)})
    assert bus.feed(pkt) == b""
    assert [bus.servo(i).goal_position for i in range(1, 19)] == [100 + i for i in range(1, 19)]
    bad = dx.instruction(0xFE, dx.SYNC_WRITE, bytes((30, 2, 1, 5)))  # truncated chunk
    assert bus.feed(bad) == b"" and bus.counters.malformed_sync_writes == 1


def test_id_change_and_factory_reset_reply_with_old_id(bus: ServoBus) -> None:
    assert parse(bus.feed(dx.write(18, ct.ID, b"\x1e")))[0].id == 18
    assert bus.servo(30).id == 30
    assert parse(bus.feed(dx.instruction(30, dx.FACTORY_RESET)))[0].id == 30
    with pytest.raises(KeyError, match="id 30"):
        bus.servo(30)
    assert len(parse(bus.feed(dx.instruction(1, dx.PING)))) == 2  # two servos now answer to id 1 (a collision)


def test_malformed_parameters_are_instruction_errors(bus: ServoBus) -> None:
    for pkt in (dx.instruction(1, dx.READ, b"\x24"), dx.instruction(1, dx.WRITE, b"\x18"),
                dx.instruction(1, dx.PING, b"\x00"), dx.instruction(1, dx.SYNC_WRITE, b"\x1e\x02"),
                dx.instruction(1, dx.BULK_READ, b"\x00")):
        (reply,) = parse(bus.feed(pkt))
        assert reply.error & dx.ERR_INSTRUCTION


def test_read_past_table_is_range_error_without_data(bus: ServoBus) -> None:
    (reply,) = parse(bus.feed(dx.read(1, 40, 20)))
    assert reply.error & dx.ERR_RANGE and reply.params == b""


def test_bad_checksum_policy(bus: ServoBus) -> None:
    bad = bytearray(dx.instruction(1, dx.PING))
    bad[-1] ^= 1
    (reply,) = parse(bus.feed(bytes(bad)))
    assert reply.error == dx.ERR_CHECKSUM
    silent = ServoBus.humanoid(bad_checksum="silent")
    assert silent.feed(bytes(bad)) == b""
    with pytest.raises(ValueError, match="bad_checksum"):
        ServoBus.humanoid(bad_checksum="shout")


def test_bulk_read_ignored_by_default_and_answered_in_mx_mode() -> None:
    pkt = dx.instruction(0xFE, dx.BULK_READ, bytes((0, 2, 1, 36, 1, 3, 43)))
    ax = ServoBus.humanoid()
    assert ax.feed(pkt) == b"" and ax.counters.bulk_reads_ignored == 1
    mx = ServoBus.humanoid(bulk_read="mx")
    replies = parse(mx.feed(pkt))
    assert [(r.id, r.params) for r in replies] == [(1, dx.u16(512)), (3, b"\x20")]


def test_servo_at_other_baud_rate_stops_listening(bus: ServoBus) -> None:
    assert parse(bus.feed(dx.write(4, ct.BAUD, b"\x22")))  # answered at the old rate, then 57600
    assert bus.feed(dx.instruction(4, dx.PING)) == b""
    slow = ServoBus(bus.servos, baud_bps=57600)
    assert parse(slow.feed(dx.instruction(4, dx.PING)))[0].id == 4


def test_faults_make_a_nonconformant_bus(bus: ServoBus) -> None:
    ping = dx.instruction(1, dx.PING)
    bus.faults = BusFaults(wrong_checksum=True)
    assert parse(bus.feed(ping)) == []
    bus.faults = BusFaults(echo=True)
    assert bus.feed(ping).startswith(ping)
    bus.faults = BusFaults(reply_to_broadcast=True)
    assert len(parse(bus.feed(dx.write(0xFE, ct.LED, b"\x00")))) == 18


def test_positions_and_advance_move_servos(bus: ServoBus) -> None:
    bus.feed(dx.write(0xFE, ct.TORQUE_ENABLE, b"\x01"))
    bus.feed(dx.write(5, ct.GOAL_POSITION, dx.u16(600)))
    for _ in range(50):
        bus.advance(8000)
    pos = bus.positions()
    assert len(pos) == 19 and abs(pos[5] - 600) <= 1 and pos[4] == 512 and pos[0] == 0
    assert bus.battery is not None and bus.battery.used_mah > 0


class FakeClock:
    now_us = 0


def test_local_port_timing_mode_paces_replies_and_tap_sees_both_ways() -> None:
    seen = []
    clock = FakeClock()
    port = LocalBusPort(ServoBus.humanoid(), clock=clock, timing=True, tap=lambda d, b: seen.append((d, b)))
    port.write(dx.instruction(1, dx.PING))
    # 6 bytes in (60 us) + 500 us return delay + 6 bytes out (60 us)
    clock.now_us = 619
    assert port.read() == b"" and port.in_waiting == 0
    clock.now_us = 620
    assert port.read() == bytes.fromhex("FF FF 01 02 00 FC")
    assert [d for d, _ in seen] == ["host->bus", "bus->host"]
    instant = LocalBusPort(ServoBus.humanoid())
    instant.write(dx.instruction(2, dx.PING))
    assert instant.in_waiting == 6 and instant.read(4) + instant.read() == dx.status(2, 0)


def test_gravity_loads_bent_legs_and_folds_them_when_limp() -> None:
    bus = ServoBus.humanoid(gravity=True)
    bus.feed(dx.write(0xFE, ct.TORQUE_ENABLE, b"\x01"))
    bus.feed(dx.write(13, ct.GOAL_POSITION, dx.u16(612)))  # knee bent ~29 degrees
    for _ in range(100):
        bus.advance(8000)
    knee, straight = bus.servo(13), bus.servo(14)
    assert 150 <= knee.present_load & 0x3FF <= 400 and straight.present_load == 0
    bus.feed(dx.write(0xFE, ct.TORQUE_ENABLE, b"\x00"))
    for _ in range(100):
        bus.advance(8000)
    assert knee.present_position > 640 and straight.present_position == 512  # the bent knee folds
