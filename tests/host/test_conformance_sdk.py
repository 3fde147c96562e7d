"""Protocol 1.0 conformance of `maslam controller --pty`, driven by the official dynamixel_sdk client.

Each server is a real subprocess on a real pty. Tests that leave a servo changed use their own servo IDs or their
own server, so the order of tests does not matter.
"""

from __future__ import annotations

import os
import random
import select
import subprocess
import time
import tty
from contextlib import contextmanager

import pytest
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

from bridge import dynamixel as dx
from firmware_emu import control_table as ct
from firmware_emu.bus import ServoBus
from helpers import Emulator

BAUD = 1_000_000
BCAST = dx.BROADCAST_ID


@contextmanager
def server(*extra: str):
    srv = Emulator(*extra, stderr=subprocess.PIPE)
    try:
        yield srv
    finally:
        assert srv.stop() == 0


@contextmanager
def sdk(path: str):
    port = PortHandler(path)
    assert port.openPort() and port.setBaudRate(BAUD)
    try:
        yield port, PacketHandler(1.0)
    finally:
        port.closePort()


@pytest.fixture(scope="module")
def shared():
    with server() as srv, sdk(srv.path) as client:
        yield client


class Raw:
    """The pty opened raw, for byte-exact exchanges."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)

    def exchange(self, sent: bytes, expect: int, quiet_s: float = 0.05) -> bytes:
        os.write(self.fd, sent)
        out = b""
        deadline = time.monotonic() + (2.0 if expect else quiet_s)
        while time.monotonic() < deadline and (len(out) < expect or not expect):
            r, _, _ = select.select([self.fd], [], [], max(0.0, deadline - time.monotonic()))
            if r:
                out += os.read(self.fd, 4096)
        if expect:  # anything extra (an echo, a stray byte) would show up here
            r, _, _ = select.select([self.fd], [], [], quiet_s)
            if r:
                out += os.read(self.fd, 4096)
        return out

    def close(self) -> None:
        os.close(self.fd)


# ------------------------------------------------------------------------------------------------ instructions
def test_ping_every_servo_and_nothing_from_absent_ids(shared) -> None:
    port, ph = shared
    for servo_id in range(1, 19):
        assert ph.ping(port, servo_id) == (ct.MODEL_NUMBER, COMM_SUCCESS, 0)
    assert ph.ping(port, 19)[1] == COMM_RX_TIMEOUT
    assert ph.broadcastPing(port)[1] != COMM_SUCCESS  # Protocol 1.0 has no broadcast ping


def test_every_address_reads_its_default(shared) -> None:
    port, ph = shared
    data, result, error = ph.readTxRx(port, 2, 0, ct.TABLE_SIZE)
    assert (result, error, len(data)) == (COMM_SUCCESS, 0, ct.TABLE_SIZE)
    for reg in ct.REGISTERS:
        read = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx}[reg.size]
        value, result, error = read(port, 2, reg.addr)
        assert (result, error) == (COMM_SUCCESS, 0), reg.name
        assert value == int.from_bytes(bytes(data[reg.addr : reg.addr + reg.size]), "little")
        if reg.default is not None:
            assert value == (2 if reg.addr == ct.ID else reg.default), reg.name
    assert data[ct.GOAL_POSITION] | data[ct.GOAL_POSITION + 1] << 8 == 512
    assert data[ct.TORQUE_LIMIT] | data[ct.TORQUE_LIMIT + 1] << 8 == 1023
    assert data[ct.PRESENT_TEMPERATURE] == 32 and 110 <= data[ct.PRESENT_VOLTAGE] <= 125
    for addr in ct.RESERVED:
        assert ph.read1ByteTxRx(port, 2, addr) == (0, COMM_SUCCESS, 0)
    _, result, error = ph.readTxRx(port, 2, 45, 10)  # past the end of the table
    assert error & dx.ERR_RANGE


def test_writes_in_and_out_of_range_and_read_only(shared) -> None:
    port, ph = shared
    assert ph.write2ByteTxRx(port, 3, ct.GOAL_POSITION, 1023) == (COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 3, ct.GOAL_POSITION, 1024)[1] & dx.ERR_RANGE
    assert ph.read2ByteTxRx(port, 3, ct.GOAL_POSITION)[0] == 1023
    assert ph.write1ByteTxRx(port, 3, ct.CW_SLOPE, 100) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 3, ct.CW_SLOPE)[0] == 64  # snapped to its band
    for addr, size in [(ct.MODEL, 2), (ct.PRESENT_POSITION, 2), (ct.PRESENT_TEMPERATURE, 1), (ct.MOVING, 1)]:
        before = ph.readTxRx(port, 3, addr, size)[0]
        write = ph.write1ByteTxRx if size == 1 else ph.write2ByteTxRx
        assert write(port, 3, addr, 7)[1] & dx.ERR_RANGE
        assert ph.readTxRx(port, 3, addr, size)[0] == before
    assert ph.write1ByteTxRx(port, 3, ct.STATUS_RETURN_LEVEL, 3)[1] & dx.ERR_RANGE
    assert ph.write2ByteTxRx(port, 3, ct.PUNCH, 10)[1] & dx.ERR_RANGE


def test_every_writable_register_at_its_limits(shared) -> None:
    port, ph = shared
    sid = 10
    skip = {ct.ID, ct.BAUD, ct.LOCK}  # tested on their own: they change who answers, or lock the table
    for reg in ct.REGISTERS:
        if not reg.writable or reg.addr in skip:
            continue
        write = ph.write1ByteTxRx if reg.size == 1 else ph.write2ByteTxRx
        read = ph.read1ByteTxRx if reg.size == 1 else ph.read2ByteTxRx
        before = read(port, sid, reg.addr)[0]
        hi = 1023 if reg.addr == ct.MOVING_SPEED else reg.hi  # joint mode
        result, error = write(port, sid, reg.addr, hi)
        assert result == COMM_SUCCESS and not error & dx.ERR_RANGE, reg.name
        assert read(port, sid, reg.addr)[0] == (ct.snap_slope(hi) if reg.name.endswith("slope") else hi), reg.name
        if hi + 1 < 1 << (8 * reg.size):
            assert write(port, sid, reg.addr, hi + 1)[1] & dx.ERR_RANGE, reg.name
        if reg.lo > 0:
            assert write(port, sid, reg.addr, reg.lo - 1)[1] & dx.ERR_RANGE, reg.name
        assert read(port, sid, reg.addr)[0] == (ct.snap_slope(hi) if reg.name.endswith("slope") else hi), reg.name
        write(port, sid, reg.addr, before)
        if reg.addr == ct.TORQUE_LIMIT or reg.name in ("temperature_limit", "min_voltage_limit", "max_voltage_limit"):
            ph.write2ByteTxRx(port, sid, ct.TORQUE_LIMIT, 1023)  # a limit at its extreme may have caused a shutdown
    assert ph.ping(port, sid) == (ct.MODEL_NUMBER, COMM_SUCCESS, 0)


def test_status_return_levels(shared) -> None:
    port, ph = shared
    sid = 11
    # the reply follows the level in force when the instruction arrived
    assert ph.write1ByteTxRx(port, sid, ct.STATUS_RETURN_LEVEL, 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, sid, ct.LED, 1)[0] == COMM_RX_TIMEOUT  # applied, not answered
    assert ph.read1ByteTxRx(port, sid, ct.LED) == (1, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, sid, ct.STATUS_RETURN_LEVEL, 0)[0] == COMM_RX_TIMEOUT  # level 1: no reply
    assert ph.read1ByteTxRx(port, sid, ct.LED)[1] == COMM_RX_TIMEOUT
    _, result, error = ph.txRxPacket(port, [0xFF, 0xFF, sid, 2, dx.PING, 0])  # PING is always answered
    assert (result, error) == (COMM_SUCCESS, 0)
    ph.write1ByteTxOnly(port, sid, ct.STATUS_RETURN_LEVEL, 2)
    assert ph.read1ByteTxRx(port, sid, ct.STATUS_RETURN_LEVEL) == (2, COMM_SUCCESS, 0)


def test_broadcast_write_and_read_draw_no_reply(shared) -> None:
    port, ph = shared
    assert ph.write1ByteTxOnly(port, BCAST, ct.CW_MARGIN, 3) == COMM_SUCCESS
    assert all(ph.read1ByteTxRx(port, i, ct.CW_MARGIN)[0] == 3 for i in range(1, 19))
    ph.write1ByteTxOnly(port, BCAST, ct.CW_MARGIN, 1)
    port.clearPort()
    assert ph.readTx(port, BCAST, ct.MODEL, 2) != COMM_SUCCESS  # the SDK itself refuses; send it raw
    assert ph.txPacket(port, [0xFF, 0xFF, BCAST, 4, dx.READ, ct.MODEL, 2, 0]) == COMM_SUCCESS
    port.is_using = False  # txPacket alone leaves the SDK's port marked busy
    time.sleep(0.05)
    assert port.getBytesAvailable() == 0


def test_sync_write_to_all_18(shared) -> None:
    port, ph = shared
    group = GroupSyncWrite(port, ph, ct.MOVING_SPEED, 2)
    for i in range(1, 19):
        assert group.addParam(i, [i * 10, 0])
    assert group.txPacket() == COMM_SUCCESS
    assert [ph.read2ByteTxRx(port, i, ct.MOVING_SPEED)[0] for i in range(1, 19)] == [i * 10 for i in range(1, 19)]
    group.clearParam()
    for i in range(1, 19):
        group.addParam(i, [0, 0])
    group.txPacket()


def test_reg_write_then_action(shared) -> None:
    port, ph = shared
    _, result, error = ph.txRxPacket(port, [0xFF, 0xFF, 4, 2, dx.ACTION, 0])
    assert result == COMM_SUCCESS and error == dx.ERR_INSTRUCTION  # nothing held
    assert ph.regWriteTxRx(port, 4, ct.GOAL_POSITION, 2, [44, 1]) == (COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 4, ct.GOAL_POSITION)[0] == 512
    assert ph.read1ByteTxRx(port, 4, ct.REGISTERED)[0] == 1
    port.clearPort()
    assert ph.action(port, BCAST) == COMM_SUCCESS
    time.sleep(0.03)
    assert port.getBytesAvailable() == 0
    assert ph.read2ByteTxRx(port, 4, ct.GOAL_POSITION)[0] == 300
    assert ph.read1ByteTxRx(port, 4, ct.REGISTERED)[0] == 0


def test_lock_refuses_eeprom_and_unlock(shared) -> None:
    port, ph = shared
    assert ph.write1ByteTxRx(port, 5, ct.LOCK, 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 5, ct.RETURN_DELAY, 10)[1] & dx.ERR_RANGE
    assert ph.write1ByteTxRx(port, 5, ct.LOCK, 0)[1] & dx.ERR_RANGE
    assert ph.read1ByteTxRx(port, 5, ct.RETURN_DELAY)[0] == 250
    assert ph.write1ByteTxRx(port, 5, ct.LED, 1) == (COMM_SUCCESS, 0)


def test_error_bits_a_client_can_provoke(shared) -> None:
    port, ph = shared
    _, _, error = ph.txRxPacket(port, [0xFF, 0xFF, 6, 2, 0x07, 0])
    assert error == dx.ERR_INSTRUCTION
    assert ph.write2ByteTxRx(port, 6, ct.GOAL_POSITION, 2000)[1] == dx.ERR_RANGE
    ph.write2ByteTxRx(port, 6, ct.CW_LIMIT, 100)
    ph.write2ByteTxRx(port, 6, ct.CCW_LIMIT, 900)
    assert ph.write2ByteTxRx(port, 6, ct.GOAL_POSITION, 950)[1] == dx.ERR_ANGLE
    assert ph.write1ByteTxRx(port, 7, ct.MAX_VOLT, 100)[1] & dx.ERR_VOLTAGE  # 10.0 V < present voltage
    assert ph.ping(port, 7)[2] & dx.ERR_VOLTAGE
    assert ph.write1ByteTxRx(port, 8, ct.TEMP_LIMIT, 20)[1] & dx.ERR_OVERHEAT
    assert ph.read2ByteTxRx(port, 8, ct.TORQUE_LIMIT)[0] == 0  # shutdown mask 0x24 includes overheating
    ph.write1ByteTxRx(port, 8, ct.TEMP_LIMIT, 70)
    assert ph.write2ByteTxRx(port, 8, ct.TORQUE_LIMIT, 1023) == (COMM_SUCCESS, 0)  # cause gone: recovered
    raw = Raw(port.port_name)
    try:
        bad = bytearray(dx.instruction(9, dx.PING))
        bad[-1] ^= 0x0F
        assert raw.exchange(bytes(bad), 6) == dx.status(9, dx.ERR_CHECKSUM)
    finally:
        raw.close()


def test_bulk_read_ignored_by_ax_bus_answered_in_mx_mode(shared) -> None:
    port, ph = shared
    params = [2, 1, ct.PRESENT_POSITION, 1, 3, ct.PRESENT_TEMPERATURE]  # (length, id, address) per servo
    assert ph.bulkReadTx(port, params, len(params)) == COMM_SUCCESS
    assert ph.readRx(port, 1, 2)[1] == COMM_RX_TIMEOUT  # an AX chain has no BULK READ: nothing answers
    with server("--bulk-read", "mx") as srv, sdk(srv.path) as (mx_port, mx):
        assert mx.bulkReadTx(mx_port, params, len(params)) == COMM_SUCCESS
        assert mx.readRx(mx_port, 1, 2) == ([0, 2], COMM_SUCCESS, 0)
        assert mx.readRx(mx_port, 3, 1) == ([32], COMM_SUCCESS, 0)


MANUAL = [  # (sent, reply) from the ROBOTIS e-manual (protocol 1.0 / AX-12A), plus two derived
    ("FF FF 01 02 01 FB", "FF FF 01 02 00 FC"),
    ("FF FF 01 04 02 2B 01 CC", "FF FF 01 03 00 20 DB"),
    ("FF FF 01 04 02 00 02 F6", "FF FF 01 04 00 0C 00 EE"),
    ("FF FF 01 02 07 F5", "FF FF 01 02 40 BC"),
    ("FF FF 01 05 04 1E F4 01 E2", "FF FF 01 02 00 FC"),
    ("FF FF FE 02 05 FA", ""),
    ("FF FF FE 0E 83 1E 04 00 10 00 50 01 01 20 02 60 03 67", ""),
    ("FF FF FE 04 03 03 01 F6", ""),
    ("FF FF 01 04 03 03 00 F4", "FF FF 01 02 00 FC"),  # (derived) ID 1 := 0, for the next example
    ("FF FF 00 02 06 F7", "FF FF 00 02 00 FD"),
    ("FF FF 01 02 01 FB", "FF FF 01 02 00 FC"),  # after the reset the servo is ID 1 again
]


def test_manual_example_packets_byte_for_byte_on_raw_pty() -> None:
    with server("--servos", "1") as srv:
        raw = Raw(srv.path)
        try:
            for sent, reply in MANUAL:
                expect = bytes.fromhex(reply)
                assert raw.exchange(bytes.fromhex(sent), len(expect)) == expect, sent
        finally:
            raw.close()


def test_eeprom_persists_across_restart_ram_and_lock_do_not(tmp_path) -> None:
    state = str(tmp_path / "flash")
    with server("--state", state) as srv, sdk(srv.path) as (port, ph):
        assert ph.write1ByteTxRx(port, 12, ct.RETURN_DELAY, 0) == (COMM_SUCCESS, 0)
        assert ph.write2ByteTxRx(port, 12, ct.MAX_TORQUE, 700) == (COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, 18, ct.ID, 40) == (COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, 12, ct.LED, 1) == (COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, 12, ct.LOCK, 1) == (COMM_SUCCESS, 0)
    # the A/B flash slots, and nothing else (a burst is written once the EEPROM stops changing, or at the stop)
    assert "slot_a.img" in os.listdir(state) and set(os.listdir(state)) <= {"slot_a.img", "slot_b.img"}
    with server("--state", state) as srv, sdk(srv.path) as (port, ph):
        assert ph.read1ByteTxRx(port, 12, ct.RETURN_DELAY)[0] == 0
        assert ph.read2ByteTxRx(port, 12, ct.TORQUE_LIMIT)[0] == 700  # reloaded from Max Torque
        assert ph.read1ByteTxRx(port, 12, ct.LED)[0] == 0 and ph.read1ByteTxRx(port, 12, ct.LOCK)[0] == 0
        assert ph.ping(port, 40)[1] == COMM_SUCCESS and ph.ping(port, 18)[1] == COMM_RX_TIMEOUT
        assert ph.factoryReset(port, 12) == (COMM_SUCCESS, 0)
    with server("--state", state) as srv, sdk(srv.path) as (port, ph):
        # the factory reset persisted too: the old ID 12 is now ID 1 (two servos answer ID 1)
        assert ph.ping(port, 12)[1] == COMM_RX_TIMEOUT
        assert ph.read1ByteTxRx(port, 1, ct.RETURN_DELAY)[0] == 250


# ------------------------------------------------------------------------------------------------------ fuzz
def test_garbage_truncated_and_bad_packets_on_the_pty_never_break_the_server(shared) -> None:
    port, ph = shared
    rng = random.Random(1234)
    raw = Raw(port.port_name)
    try:
        chunks = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))) for _ in range(30)]
        chunks += [dx.read(1, 36, 2)[:k] for k in range(1, 8)]  # truncated
        chunks += [b"\xff\xff\x01\xf0\x02", b"\xff\xff\x01\x00\x01", b"\xff\xff\xff\xff\xff"]  # bad lengths
        for chunk in chunks:
            got = raw.exchange(chunk, 0, quiet_s=0.005)
            replies = dx.PacketParser().feed(got)
            assert sum(len(p) for p in replies) == len(got)  # whole status packets or nothing
            for pkt in replies:
                assert 1 <= pkt.id <= 18 and pkt.code & 0x80 == 0
        time.sleep(0.12)  # longer than the 100 ms gap: any partial packet is dropped
        assert raw.exchange(dx.instruction(1, dx.PING), 6) == dx.status(1, 0)
    finally:
        raw.close()
    assert ph.ping(port, 2)[1] == COMM_SUCCESS


def expected_answers(bus: ServoBus, pkt: dx.Packet) -> int:
    """How many status packets a real AX chain answers with (the rules of docs/firmware.md)."""
    if pkt.id == BCAST:
        return 0
    servos = [s for s in bus.servos if s.id == pkt.id and bus._listening(s)]
    if not pkt.checksum_ok and bus.bad_checksum == "silent":
        return 0
    level = {dx.PING: 0, dx.READ: 1}.get(pkt.code, 2)
    return sum(1 for s in servos if s.status_return_level >= level)


def test_1e5_random_packets_in_process() -> None:
    rng = random.Random(99)
    bus = ServoBus.humanoid()
    codes = [1, 2, 3, 4, 5, 6, 0x83, 0x92, 0, 7, 0x55, 0xFF]
    addresses = list(range(0, 50)) + [50, 60, 255]
    for n in range(100_000):
        if n % 5000 == 0:
            bus = ServoBus.humanoid()
        dev = rng.choice((rng.randrange(1, 19), BCAST, rng.randrange(0, 254)))
        code = rng.choice(codes)
        if code == dx.FACTORY_RESET and rng.random() < 0.9:
            code = dx.READ
        params = bytes([rng.choice(addresses)]) + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 6)))
        if rng.random() < 0.2:
            params = params[: rng.randrange(0, 2)]
        pkt = bytearray(dx.instruction(dev, code, params))
        good = rng.random() > 0.1
        if not good:
            pkt[-1] ^= 0x5A
        model = dx.Packet(dev, code, params, checksum_ok=good)
        want = expected_answers(bus, model)
        cut = rng.randrange(1, len(pkt) + 1)
        reply = bus.feed(bytes(pkt[:cut])) + bus.feed(bytes(pkt[cut:]))
        replies = dx.PacketParser().feed(reply)
        assert len(replies) == want, (n, pkt.hex(" "))
        assert sum(len(r) for r in replies) == len(reply)  # nothing but whole status packets
        for r in replies:
            assert r.id == dev and r.code & 0x80 == 0
            if code == dx.READ and good and len(params) == 2 and not r.code & (dx.ERR_RANGE | dx.ERR_INSTRUCTION):
                assert len(r.params) == params[1]
            elif code != dx.READ or not good:
                assert r.params == b""
            if not good:
                assert r.code & dx.ERR_CHECKSUM
        bus.advance(1000)
    assert bus.parser.pending == 0


# ------------------------------------------------------------------------------- a deliberately faulty emulator
def test_sdk_notices_a_faulty_emulator() -> None:
    """The fault options exist to prove conformance checks can fail; here the official client sees each fault."""
    with server("--fault", "wrong_checksum") as srv, sdk(srv.path) as (port, ph):
        assert ph.read2ByteTxRx(port, 1, ct.MODEL)[1] != COMM_SUCCESS
    with server("--fault", "echo") as srv, sdk(srv.path) as (port, ph):
        value, result, error = ph.read2ByteTxRx(port, 1, ct.PRESENT_POSITION)
        assert (value, result, error) != (512, COMM_SUCCESS, 0)  # the echo is parsed as the status packet
    with server("--fault", "reply_to_broadcast") as srv:
        raw = Raw(srv.path)
        try:
            assert len(raw.exchange(dx.write(BCAST, ct.LED, b"\x01"), 6 * 18)) == 6 * 18
        finally:
            raw.close()
