"""The fast paths of the per-tick loop give what the general code gives: same bytes, same servo state.

Each test runs the shortcut and the general path (or a reference built from the public codec) side by side.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from bridge import dynamixel as dx
from bridge.irda import sir
from firmware_emu import control_table as ct
from firmware_emu.bus import LocalBusPort, ServoBus
from firmware_emu.controller import Controller
from firmware_emu.servo import AX12, SLOW_UPDATE_US
from phone_app.fixedpoint import isqrt_array
from world.accelerometer import Accelerometer


def _state(s: AX12) -> tuple:
    return (s.position, s.velocity, s.motor_torque_nm, s.current_a, s.temperature_c, s.errors, s._target,
            s.slow_elapsed_us, s._heat_acc, s._overload_us, s.snapshot())


def test_goal_sync_write_is_byte_for_byte_the_codecs():
    rng = random.Random(7)
    for _ in range(500):
        goals = {j: rng.randrange(0, 1024) for j in rng.sample(range(0, 254), rng.randrange(1, 19))}
        params = bytes([ct.GOAL_POSITION, 2] + [b for j, g in goals.items() for b in (j, g & 0xFF, g >> 8)])
        assert Controller._goal_packet(None, goals) == dx.instruction(dx.BROADCAST_ID, dx.SYNC_WRITE, params)


def test_one_packet_fast_path_parses_like_the_hunt():
    rng = random.Random(3)
    packets = [dx.read(5, 40, 4), dx.status(3, 0, b"\x10\x02\x78\x20"), dx.sync_write(30, 2, {1: b"\x00\x02"})]
    packets += [p[:-1] + bytes(((p[-1] + 1) & 0xFF,)) for p in packets]  # bad checksums take the general path
    for _ in range(200):
        packets.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12))))
    for keep_bad in (False, True):
        for data in packets:
            fast = dx.PacketParser(keep_bad=keep_bad)
            slow = dx.PacketParser(keep_bad=keep_bad)
            got_slow = slow.feed(b"\x00" + data)  # a leading garbage byte forces the general hunt
            slow.counters.garbage_bytes -= 1
            assert fast.feed(data) == got_slow
            assert fast.counters == slow.counters and fast.pending == slow.pending


def test_unchanged_goal_write_leaves_the_servo_as_a_full_write_does():
    for goal, limits in ((512, (0, 1023)), (900, (100, 800)), (50, (100, 800)), (300, (0, 0))):
        a, b = AX12(1), AX12(1)
        for s in (a, b):
            s.write(ct.CW_LIMIT, dx.u16(limits[0]) + dx.u16(limits[1]))
            s.write(ct.GOAL_POSITION, dx.u16(goal))
        a.write(ct.GOAL_POSITION, dx.u16(goal))  # the skipped path
        b.write(ct.GOAL_POSITION - 1, bytes((b.table[ct.GOAL_POSITION - 1],)) + dx.u16(goal))  # the general path
        assert _state(a) == _state(b)


def test_partial_read_returns_what_a_whole_table_read_returns():
    s = AX12(4)
    s.write(ct.TORQUE_ENABLE, b"\x01")
    s.write(ct.GOAL_POSITION, dx.u16(700))
    for _ in range(7):
        s.advance(8000)
    for addr in range(ct.TABLE_SIZE):
        for length in range(1, ct.TABLE_SIZE - addr + 1):
            err, data = s.read(addr, length)
            assert data == s.snapshot()[addr : addr + length]


def _bank(count: int = 18) -> ServoBus:
    return ServoBus([AX12(i) for i in range(1, count + 1)])


def test_servos_asleep_at_rest_follow_the_full_physics_step():
    """The same script of goals, loads and torque changes on a bus (asleep servos skipped) and on servos stepped
    one by one with `AX12.advance` (never skipped) gives the same state and readings every tick."""
    fast, slow = _bank(6), _bank(6)
    asleep = 0
    for tick in range(3000):
        for bus in (fast, slow):
            r = random.Random(tick)
            for s in bus.servos:
                if r.random() < 0.02:
                    s.write(ct.GOAL_POSITION, dx.u16(r.randrange(200, 800)))
                if r.random() < 0.01:
                    s.external_torque_nm = r.choice([0.0, 0.05, 0.3, -1.2, 2.0])
                if r.random() < 0.003:
                    s.write(ct.TORQUE_ENABLE, bytes((r.randrange(2),)))
                if r.random() < 0.002:
                    s.write(ct.TORQUE_LIMIT, dx.u16(r.choice([0, 300, 1023])))
        asleep += sum(s._asleep for s in fast.servos)
        fast.advance(8000)
        for s in slow.servos:
            s.advance(8000)
        assert fast.positions() == [0] + [s.present_position for s in slow.servos] + [0] * 12
        for a, b in zip(fast.servos, slow.servos, strict=True):
            assert _state(a) == _state(b), tick
    assert asleep > 3000  # the skip was taken, often


def test_an_asleep_servo_keeps_its_slow_update_on_time():
    bus = _bank(1)
    s = bus.servos[0]
    temps = []
    for _ in range(5 * SLOW_UPDATE_US // 8000):
        bus.advance(8000)
        temps.append(s.temperature_c)
    assert s._asleep
    ref = AX12(1)
    ref_temps = []
    for _ in range(len(temps)):
        ref.advance(8000)
        ref_temps.append(ref.temperature_c)
    assert temps == ref_temps


def _twin_humanoids(battery: bool) -> tuple[ServoBus, ServoBus]:
    from firmware_emu.servo import Battery, FixedSupply

    pair = []
    for _ in range(2):
        bus = ServoBus.humanoid(battery=Battery() if battery else None, gravity=True)
        if not battery:  # a bench supply each, whose voltage the script moves
            supply = FixedSupply()
            bus.battery = None
            for s in bus.servos:
                s.supply = supply
        pair.append(bus)
    return pair[0], pair[1]


@pytest.mark.parametrize("battery", [False, True])
def test_servos_out_of_the_step_follow_the_full_physics_step_through_every_wake(battery):
    """A bus keeping its sleepers out of the step (their time counted once for all, each slow update run when it
    falls due) against the same servos stepped one by one: every way of waking a sleeper (goals, torques set to
    another value or to the same one, static loads, torque enable and limit, a power cycle, a step asked of a
    sleeper directly, a shutdown at a slow update from a supply that sagged under it), steps of every length
    (shorter and longer than the slow period), with and without a battery: the same state and positions."""
    fast, slow = _twin_humanoids(battery)
    managed = woken_by_slow = 0
    for tick in range(4000):
        r = random.Random(tick)
        dt = r.choice([8000] * 12 + [1000, 30_000, 150_000])
        for bus in (fast, slow):
            r = random.Random(tick * 7 + 1)
            if tick == 1500:  # the supply sags: a voltage alarm that shuts servos down at their next slow update
                for s in bus.servos:
                    s.write(ct.ALARM_SHUTDOWN, bytes((s.table[ct.ALARM_SHUTDOWN] | dx.ERR_VOLTAGE,)))
            if tick == 1700 and not battery:
                bus.servos[0].supply.voltage = 5.0
            if tick == 2600 and not battery:
                bus.servos[0].supply.voltage = 12.0
            for s in bus.servos:
                x = r.random()
                if x < 0.01:
                    s.write(ct.GOAL_POSITION, dx.u16(r.randrange(200, 800)))
                elif x < 0.02:
                    s.external_torque_nm = r.choice([0.0, -0.0, 0.05, 0.3, -1.2, 2.0, s.external_torque_nm])
                elif x < 0.022:
                    s.posture_torque_nm = r.choice([0.0, 0.04, -0.6])
                elif x < 0.024:
                    s.gravity_nm = r.choice([s.gravity_nm, 0.0, -0.3])
                elif x < 0.026:
                    s.write(ct.TORQUE_ENABLE, bytes((r.randrange(2),)))
                elif x < 0.028:
                    s.write(ct.TORQUE_LIMIT, dx.u16(r.choice([0, 300, 1023])))
                elif x < 0.029:
                    s.power_on()
                elif x < 0.030:
                    s.advance(r.choice([500, 8000]))  # a step asked of it directly, between the bus's steps
        managed += sum(s._sleep_bus is fast for s in fast.servos)
        before = {id(s) for s in fast.servos if s._sleep_bus is fast}
        fast.advance(dt)
        woken_by_slow += sum(id(s) in before and s._sleep_bus is None for s in fast.servos)
        for s in slow.servos:
            s.advance(dt)
        if slow.battery is not None:
            slow.battery.draw(sum(s.current_a for s in slow.servos), dt)
        assert fast.positions() == slow.positions()
        for a, b in zip(fast.servos, slow.servos, strict=True):
            assert _state(a) == _state(b), tick
    assert managed > 10_000, managed  # the sleepers were out of the step, often
    if not battery:
        assert woken_by_slow > 0, woken_by_slow  # a slow update shut a sleeper down, which woke it


def test_positions_with_sleepers_held_are_every_servo_read():
    bus = _bank()
    port = LocalBusPort(bus)
    for tick in range(600):
        if tick % 50 == 0:
            port.write(Controller._goal_packet(None, {i: 400 + (tick + 37 * i) % 300 for i in range(1, 19)}))
        if tick == 300:  # an id changed through the bus: reindexed, the held positions follow
            port.write(dx.write(18, ct.ID, b"\x13"))
            port.read()
        bus.advance(8000)
        want = [0] * 20
        for s in bus.servos:
            want[s.id] = s.present_position
        assert bus.positions() == want[:len(bus.positions())]
    assert bus.positions()[19] == bus.servos[-1].present_position  # id 19: the general path


def test_sync_write_of_unchanged_goals_reaches_the_bus_unchanged():
    bus = _bank()
    seen = []
    port = LocalBusPort(bus, tap=lambda d, data: seen.append(data))
    goals = {i: 512 for i in range(1, 19)}
    packet = Controller._goal_packet(None, goals)
    for _ in range(3):
        port.write(packet)
    assert seen == [packet] * 3
    assert bus.counters.instructions == 3


def test_accelerometer_matches_the_array_arithmetic():
    a = Accelerometer(np.random.default_rng(2))
    ref_rng = np.random.default_rng(2)
    for k in range(-400, 400):
        g = (k * 0.009, 0.0045 * k, 1.0 - k * 0.0009)
        ref = np.clip(np.rint(np.asarray(g) * 1000.0 / 18 + ref_rng.normal(0.0, 0.5, 3)), -128, 127).astype(int)
        assert a.quantise(g) == tuple(int(v) for v in ref)
    with pytest.raises(ValueError):
        a.quantise((math.nan, 0.0, 1.0))


def test_isqrt_array_is_the_floor_square_root():
    rng = np.random.default_rng(0)
    values = np.concatenate([np.arange(0, 3000), rng.integers(0, 2**63 - 1, 2000), [2**63 - 1, 2**62, 2**62 - 1]])
    got = isqrt_array(values)
    assert got.dtype == np.int64 and got.shape == values.shape
    assert all(int(r) == math.isqrt(int(v)) for r, v in zip(got.tolist(), values.tolist(), strict=True))
    assert isqrt_array(np.int64(49)).shape == ()
    with pytest.raises(ValueError):
        isqrt_array([4, -1])


def test_sir_receiver_runs_give_the_byte_machine_result():
    rng = random.Random(5)
    for _ in range(300):
        parts = []
        for _ in range(rng.randrange(1, 12)):
            if rng.random() < 0.7:
                parts.append(sir.wrap(bytes(rng.randrange(256) for _ in range(rng.randrange(0, 70))),
                                      rng.randrange(0, 12)))
            else:
                parts.append(bytes(rng.choice([0xC0, 0xC1, 0x7D, 0xFF, 0x00, 0x41]) for _ in range(rng.randrange(8))))
        data = b"".join(parts)
        max_frame = rng.choice([16, 64, sir.DEFAULT_MAX_FRAME])
        whole, single = sir.SirReceiver(max_frame=max_frame), sir.SirReceiver(max_frame=max_frame)
        frames = whole.feed(data)
        by_byte = []  # the state machine itself, one handler call per byte
        for b in data:
            frame = single._handlers[single.state](single, b)
            if frame is not None:
                by_byte.append(frame)
        assert frames == by_byte
        assert whole.counters == single.counters and whole.state == single.state
        assert whole.media_busy == single.media_busy and bytes(whole._buf) == bytes(single._buf)


def test_crc_register_through_crc_hqx_is_the_bytewise_register():
    from bridge import crc

    rng = random.Random(11)
    for n in [*range(0, 70), 300, 2050]:
        for _ in range(20):
            data = bytes(rng.randrange(256) for _ in range(n))
            reg = rng.randrange(0x10000)
            assert crc.update(reg, data) == crc.update_bytewise(reg, data)
            assert crc.update(reg, bytearray(data)) == crc.update_bytewise(reg, data)
    assert crc.x25(b"123456789") == 0x906E


def test_a_packet_seen_before_parses_as_the_first_time():
    packets = [dx.read(5, 40, 4), dx.status(3, 0, b"\x10\x02\x78\x20"), dx.sync_write(30, 2, {1: b"\x00\x02"})]
    remembering, fresh_counts = dx.PacketParser(), dx.ParserCounters()
    for _ in range(3):
        for data in packets:
            fresh = dx.PacketParser()
            assert remembering.feed(data) == fresh.feed(data)
            fresh_counts.packets += fresh.counters.packets
    assert remembering.counters == fresh_counts
    # a split packet, and one after garbage, still take the general path with the remembered one in the middle
    assert remembering.feed(packets[0][:3]) == [] and remembering.feed(packets[0][3:] + packets[1]) == [
        dx.PacketParser().feed(p)[0] for p in packets[:2]]
    assert len(dx.PacketParser(keep_bad=True).feed(packets[0][:-1] + b"\x00")) == 1  # a bad one is not remembered


def test_status_replies_are_the_codecs():
    bus = _bank()
    for sid in (1, 7, 18):
        for addr, length in ((ct.PRESENT_LOAD, 4), (0, 50), (ct.PRESENT_POSITION, 2), (49, 2)):
            s = bus.servo(sid)
            reply = bus.feed(dx.read(sid, addr, length))
            error, data = s.read(addr, length)
            assert reply == dx.status(sid, error, data)


def test_remembered_goal_writes_follow_an_id_change():
    packet = Controller._goal_packet(None, {i: 300 + i for i in range(1, 19)})
    bus, fresh = _bank(), _bank()
    bus.feed(packet)  # decoded and remembered
    for b in (bus, fresh):  # servo 18 becomes 30 (a WRITE reindexes the bus)
        b.feed(dx.write(18, ct.ID, b"\x1e"))
        b.feed(dx.write(30, ct.GOAL_POSITION, dx.u16(700)))
        b.feed(Controller._goal_packet(None, {i: 400 + i for i in range(1, 18)}))
    bus.feed(packet)  # remembered from before the change: no servo 18 any more, servo 30 keeps its goal
    fresh.feed(packet)
    assert [(s.id, s.goal_position) for s in bus.servos] == [(s.id, s.goal_position) for s in fresh.servos]
    assert bus.servos[-1].goal_position == 700


def test_goal_packets_packed_from_a_row_are_the_dictionary_build():
    """`Controller._goal_packet_row` (one struct call for a playback row) against `_goal_packet` of the same goals
    as a dictionary, for joint orders of 1 to 83 unique ids and goals over the whole uint16 range; the orders the
    dictionary path must take (a repeated id, an id outside a byte, too many joints) get no row layout."""
    rng = random.Random(9)
    for _ in range(600):
        ids = rng.sample(range(0, 256), rng.choice([1, 2, 17, 18, 18, 40, 83]))
        goals = [rng.choice([0, 1, 255, 256, 511, 512, 1023, 1024, 65535, rng.randrange(65536)]) for _ in ids]
        layout = Controller._row_layout(ids)
        by_dict = Controller._goal_packet(None, dict(zip(ids, goals, strict=True)))
        assert Controller._goal_packet_row(layout, goals) == by_dict
    assert Controller._row_layout([1, 2, 2]) is None
    assert Controller._row_layout([1, 256]) is None
    assert Controller._row_layout(list(range(84))) is None


def test_goal_packets_from_playback_rows_are_the_dictionary_paths():
    from bridge import phonelink
    from bridge.stream import memory_pair
    from firmware_emu.motion.playback import PlaybackEngine
    from firmware_emu.motion.project_format import load_project
    from motions import default_motion_path

    motion_set, _ = load_project(default_motion_path())
    sent: list[bytes] = []
    bus = _bank()
    phone, host = memory_pair("phone", "controller")
    port = LocalBusPort(bus, tap=lambda d, data: sent.append(data) if d == "host->bus" else None)
    controller = Controller(motion_set, port, host)
    page = motion_set.commands["forward"]
    phone.write(phonelink.play(1, page, 3).encode())
    reference = PlaybackEngine(motion_set, tick_us=controller.tick_us)
    reference.sync_positions([0] + [512] * 18)
    reference.play(page, 3)
    expected = []
    for k in range(1500):
        controller.tick(k * 8000)
        bus.advance(8000)
        goals = reference.tick() if k else None  # the controller's engine starts playing at its first tick
        if goals is not None and not reference.pop_slopes():
            expected.append(Controller._goal_packet(None, goals))
    got = [p for p in sent if p[2] == dx.BROADCAST_ID and p[4] == dx.SYNC_WRITE and p[5] == ct.GOAL_POSITION]
    assert len(got) > 150 and got == expected


def test_sir_stuffing_by_replacement_is_the_bytewise_rule():
    rng = random.Random(13)
    for _ in range(2000):
        data = bytes(rng.choice([0xC0, 0xC1, 0x7D, 0xE0, 0xE1, 0x5D, 0xFF, 0x00]) for _ in range(rng.randrange(40)))
        assert sir.stuff(data) == sir.stuff_bytewise(data)
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(80)))
        assert sir.stuff(data) == sir.stuff_bytewise(data) and sir.stuff(bytearray(data)) == sir.stuff_bytewise(data)


def test_remembered_sir_chunks_give_the_state_machines_answer():
    rng = random.Random(17)
    frames = [sir.wrap(bytes(rng.randrange(256) for _ in range(rng.randrange(2, 8))), rng.choice([0, 1, 10]))
              for _ in range(6)]
    noise = [b"\x00", b"\xc1", b"\x7d\x7d", b"\xc0\x41\x42"]
    remembering = sir.SirReceiver(max_frame=16)
    for _ in range(400):
        chunk = b"".join(rng.choice(frames + noise) for _ in range(rng.randrange(1, 4)))
        if rng.random() < 0.2:
            chunk = chunk[: rng.randrange(len(chunk) + 1)]  # a chunk cut mid-frame
        fresh = sir.SirReceiver(max_frame=16)
        fresh.state, fresh._buf[:] = remembering.state, remembering._buf
        fresh.counters = sir.SirCounters(**vars(remembering.counters))
        fresh.media_busy = remembering.media_busy
        assert remembering.feed(chunk) == fresh._feed(chunk)
        assert (remembering.counters, remembering.state, bytes(remembering._buf), remembering.media_busy) == (
            fresh.counters, fresh.state, bytes(fresh._buf), fresh.media_busy)
    assert remembering._seen  # some chunks were answered from memory


def test_short_frames_wrapped_once_are_the_same_bytes():
    for payload in (b"\xfe\x11", b"\x03\x31", b"\xc0\x7d", b"\x01\x02\x03\x04", b"\x05" * 5):
        for xbofs in (0, 1, 10):
            first, again = sir.wrap(payload, xbofs), sir.wrap(payload, xbofs)
            check = sir.fcs(payload)
            assert first == again == bytes([0xFF] * xbofs + [0xC0]) + sir.stuff_bytewise(
                payload + bytes((check & 0xFF, check >> 8))) + b"\xc1"


def test_a_memory_pipe_still_wakes_a_waiting_reader():
    import threading
    import time

    from bridge.stream import memory_pair

    a, b = memory_pair()
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(b.read(timeout=5.0)))
    reader.start()
    deadline = time.monotonic() + 5.0
    while not b._inbox.waiting and time.monotonic() < deadline:  # the reader is blocked in its wait
        time.sleep(0.001)
    t0 = time.monotonic()
    a.write(b"\x01\x02")
    reader.join(5.0)
    assert got == [b"\x01\x02"] and time.monotonic() - t0 < 2.0
    assert b.read() == b"" and a.write(b"xy") == 2 and b.read() == b"xy"  # nobody waiting: no notify, same bytes


def _port_state(port: LocalBusPort) -> tuple:
    bus = port.bus
    return (port.bytes_written, port.bytes_read, bus.counters, bus.parser.counters, bus.parser.pending,
            [_state(s) for s in bus.servos])


def test_a_fused_read_round_trip_is_write_read_and_parse():
    """`LocalBusPort.read_status` against `write` + `read` + a `PacketParser` on a twin bus: the same (id, error,
    parameters) and every counter and servo state the same; where it declines, the general path is the answer."""
    rng = random.Random(11)
    fused, plain = _bank(6), _bank(6)
    fused_port, plain_port = LocalBusPort(fused), LocalBusPort(plain)
    for bus in (fused, plain):
        bus.servos[2].write(ct.STATUS_RETURN_LEVEL, b"\x00")  # answers nothing but PING: declined
        bus.servos[3].write(ct.ALARM_LED, b"\x7f")
        bus.servos[4].baud_bps = 57_600  # deaf to this bus: declined (no reindex: the live check must see it)
        bus.servos[1].id = 2  # two servos answer to id 2 behind the bus's back: declined
        bus.reindex()
    taken = declined = 0
    for step in range(3000):
        sid = rng.choice([1, 2, 3, 4, 5, 6, 7, dx.BROADCAST_ID])
        addr, length = rng.choice([(ct.PRESENT_LOAD, 4), (ct.PRESENT_POSITION, 2), (0, 50), (48, 4), (0, 0)])
        packet = dx.read(sid, addr, length)
        if rng.random() < 0.05:  # a packet never seen before: declined, then the general path remembers it
            packet = dx.read(sid, addr, min(50, length + 1))
        for bus in (fused, plain):  # the same motion on both
            r = random.Random(step)
            for s in bus.servos:
                if r.random() < 0.05:
                    s.write(ct.TORQUE_ENABLE, b"\x01")
                    s.write(ct.GOAL_POSITION, dx.u16(r.randrange(0, 1024)))
                s.external_torque_nm = r.choice([0.0, 0.0, 0.4, -1.6])
            bus.advance(8000)
        got = fused_port.read_status(packet)
        if got is None:
            declined += 1
            fused_port.write(packet)
            reply = fused_port.read()
            ref = dx.PacketParser().feed(reply)
            got = (ref[0].id, ref[0].error, ref[0].params) if ref else None
        else:
            taken += 1
        plain_port.write(packet)
        ref = dx.PacketParser().feed(plain_port.read())
        assert got == ((ref[0].id, ref[0].error, ref[0].params) if ref else None), step
        assert _port_state(fused_port) == _port_state(plain_port), step
    assert taken > 1000 and declined > 500


def test_a_fused_read_declines_where_the_wire_would_differ():
    packet = dx.read(3, ct.PRESENT_LOAD, 4)
    bus = _bank()
    port = LocalBusPort(bus)
    assert port.read_status(packet) is None  # not yet parsed once: the general path first
    port.write(packet)
    port.read()
    assert port.read_status(packet) is not None
    assert port.read_status(bytearray(packet)) is None
    port.write(dx.instruction(5, dx.PING))  # a reply still waiting to be read
    assert port.read_status(packet) is None
    port.read()
    port.bus.parser.feed(b"\xff\xff\x03")  # half a packet in the bus's parser
    assert port.read_status(packet) is None
    port.bus.parser.reset()
    for fault in ("echo", "wrong_checksum", "stray_byte"):
        setattr(bus.faults, fault, True)
        assert port.read_status(packet) is None
        setattr(bus.faults, fault, False)
    tapped = LocalBusPort(bus, tap=lambda d, data: None)
    assert tapped.read_status(packet) is None
    port.close()
    assert port.read_status(packet) is None


def test_the_guard_poll_through_the_fused_read_is_the_general_polls():
    """Two controllers polling the guard, one with the port's fused READ and one without: the same guard state
    and counters tick after tick, an alarm included (a servo pushed until it overloads)."""
    from bridge.stream import memory_pair

    ends, ctls = [], []
    for fused in (True, False):
        bus = _bank()
        phone, host = memory_pair("phone", "controller")
        ctl = Controller(None, LocalBusPort(bus), host)
        if not fused:
            ctl._read_status = None
        ctl.phone_session = True
        ends.append((bus, phone))
        ctls.append(ctl)
    for bus, _ in ends:
        bus.feed(dx.write(dx.BROADCAST_ID, ct.TORQUE_ENABLE, b"\x01"))
        bus.feed(dx.write(7, ct.GOAL_POSITION, dx.u16(900)))
        bus.servos[6].external_torque_nm = -3.0  # stalls and overloads
    for k in range(400):
        for ctl, (bus, _) in zip(ctls, ends, strict=True):
            ctl.tick(k * 8000)
            bus.advance(8000)
        a, b = ctls
        assert (a.guard.last, a.guard.alarm, a.guard.counters, a.counters, a._bus_parser.counters) == \
            (b.guard.last, b.guard.alarm, b.guard.counters, b.counters, b._bus_parser.counters), k
    assert ctls[0].guard.alarm is not None
    assert ends[0][1].read() == ends[1][1].read()  # the same ALARM to the phone


def test_goal_writes_decoded_in_one_unpack_are_the_bytewise_decode():
    """`ServoBus._decode_goals` unpacks a packet to servos it all reaches in one struct call; a packet naming ids
    the bus lacks takes the per-triple decode. Both against the bytes read one triple at a time."""
    rng = random.Random(5)
    bus = _bank()
    for _ in range(400):
        ids = rng.sample(range(1, 19), rng.randrange(1, 19)) if rng.random() < 0.7 else \
            [rng.randrange(0, 40) for _ in range(rng.randrange(1, 19))]
        goals = [rng.randrange(0, 1 << 16) for _ in ids]
        triples = [b for sid, g in zip(ids, goals, strict=True) for b in (sid, g & 0xFF, g >> 8)]
        params = bytes([ct.GOAL_POSITION, 2] + triples)
        servos, decoded = bus._decode_goals(params)
        on_bus = [(sid, g) for sid, g in zip(ids, goals, strict=True) if 1 <= sid <= 18]
        assert [s.id for s in servos] == [sid for sid, _ in on_bus]
        assert type(decoded) is tuple and list(decoded) == [g for _, g in on_bus]


def test_a_fused_exchange_is_write_then_read():
    """`LocalBusPort.exchange` against `write` + `read` on a twin bus, over every kind of instruction (replies,
    none, several, bad checksums, faults switched on and off): the same bytes back, every counter and servo state
    the same, packets never seen before and packets cut in two included; where it declines (a reply waiting),
    the general path is the answer."""
    rng = random.Random(21)
    fused, plain = _bank(6), _bank(6)
    fused_port, plain_port = LocalBusPort(fused), LocalBusPort(plain)
    kinds = [lambda: dx.read(rng.randrange(1, 9), rng.choice([0, 24, 30, 36, 40, 46, 49]), rng.randrange(1, 8)),
             lambda: dx.instruction(rng.choice([1, 2, 6, 9, dx.BROADCAST_ID]), dx.PING),
             lambda: dx.write(rng.choice([3, dx.BROADCAST_ID]), ct.GOAL_POSITION, dx.u16(rng.randrange(1024))),
             lambda: dx.write(rng.randrange(1, 7), ct.LED, bytes((rng.randrange(2),))),
             lambda: Controller._goal_packet(None, {i: rng.choice([500, 512, 530]) for i in range(1, 7)}),
             lambda: dx.read(4, 40, 4)[:-1] + b"\x00",  # a bad checksum: never remembered, always declined
             lambda: dx.instruction(2, 0x55)]  # an unknown instruction
    taken = 0
    rest = b""
    for step in range(3000):
        packet = rest or rng.choice(kinds)()
        rest = b""
        if rng.random() < 0.03:  # half a packet now, the rest next step: the parser holds it in between
            cut = rng.randrange(1, len(packet))
            packet, rest = packet[:cut], packet[cut:]
        if rng.random() < 0.02:
            fault = rng.choice(["echo", "wrong_checksum", "stray_byte", "reply_to_broadcast"])
            value = not getattr(fused.faults, fault)
            setattr(fused.faults, fault, value)
            setattr(plain.faults, fault, value)
        got = fused_port.exchange(packet)
        if got is None:
            fused_port.write(packet)
            got = fused_port.read()
        else:
            taken += 1
        plain_port.write(packet)
        assert got == plain_port.read(), step
        assert _port_state(fused_port) == _port_state(plain_port), step
        for bus in (fused, plain):
            bus.advance(8000)
    assert taken == 3000
    fused_port.write(dx.instruction(1, dx.PING))  # a reply waiting: declined
    assert fused_port.exchange(dx.instruction(1, dx.PING)) is None


def test_the_load_block_read_is_the_general_live_register_sync():
    """`AX12.read(40, 4)` (the load guard's poll) takes `_load_block`; the general `_sync_present(40, 44)` must
    leave the same four bytes, for loads both ways, stalls, a sagging or dead supply and hot or cold cases."""
    from firmware_emu.servo import Battery, FixedSupply

    rng = random.Random(8)
    cases = 0
    for trial in range(300):
        s = AX12(rng.randrange(1, 19), supply=rng.choice([FixedSupply(), FixedSupply(rng.uniform(7.0, 14.0))]))
        s.write(ct.TORQUE_ENABLE, b"\x01")
        s.write(ct.GOAL_POSITION, dx.u16(rng.randrange(1024)))
        s.external_torque_nm = rng.choice([0.0, 0.3, -0.8, 2.5, -3.0])
        for _ in range(rng.randrange(0, 40)):
            s.advance(8000)
        s.temperature_c = rng.choice([s.temperature_c, -5.0, 260.0, rng.uniform(20, 90)])
        s.supply = rng.choice([s.supply, FixedSupply(0.0), FixedSupply(30.0), Battery()])  # a dead one too
        error, data = s.read(ct.PRESENT_LOAD, 4)
        s.table[ct.PRESENT_LOAD : ct.PRESENT_LOAD + 4] = b"\x00\x00\x00\x00"
        s._sync_present(ct.PRESENT_LOAD, ct.PRESENT_LOAD + 4)
        assert data == bytes(s.table[ct.PRESENT_LOAD : ct.PRESENT_LOAD + 4]), trial
        assert error == s.errors
        cases += data[1] >= 4  # a CW load (bit 10) among them
    assert cases > 20


def test_the_load_block_kept_bytes_are_the_arithmetic_poll_after_poll():
    """`_load_block` skips the load arithmetic for an idle motor and keeps the voltage and temperature bytes with
    their floats: polled again and again while torque, supply and temperature change (often back to a value seen
    before, 0.0 and -0.0 among them, a dead supply too), every poll's four bytes are `_sync_present(40, 44)`'s."""
    from firmware_emu.servo import FixedSupply

    rng = random.Random(12)
    s = AX12(7)
    supplies = [FixedSupply(), FixedSupply(11.96), FixedSupply(0.0), FixedSupply(7.04)]
    kept = 0
    for poll in range(3000):
        if rng.random() < 0.3:
            s.motor_torque_nm = rng.choice([0.0, -0.0, 0.0, 0.7, -0.7, 1.4999, -2.2, 1e-12])
        if rng.random() < 0.1:
            s.supply = rng.choice(supplies)
        if rng.random() < 0.2:
            s.temperature_c = rng.choice([32.0, 32.4999, 32.5, 70.2, -3.0, 300.0])
        before = (s._volts_byte, s._temperature_byte)
        error, data = s.read(ct.PRESENT_LOAD, 4)
        kept += before == (s._volts_byte, s._temperature_byte)
        s.table[ct.PRESENT_LOAD : ct.PRESENT_LOAD + 4] = b"\xaa\xaa\xaa\xaa"
        s._sync_present(ct.PRESENT_LOAD, ct.PRESENT_LOAD + 4)
        assert data == bytes(s.table[ct.PRESENT_LOAD : ct.PRESENT_LOAD + 4]), poll
        assert error == s.errors
    assert kept > 1000
    s.supply = FixedSupply(math.nan)  # the arithmetic raises on a NaN: so does the kept path
    with pytest.raises(ValueError):
        s.read(ct.PRESENT_LOAD, 4)


def test_step_keys_taken_from_the_previous_step_are_the_arrays_keys():
    """The engine takes a step's plan key and target from the step it follows (`_hops`) once it has seen the
    pair; an engine made to forget them every tick works each out from its arrays. The same random script of
    commands, stops, halts mid-step and resynchronisations gives the same rows, targets and events."""
    from firmware_emu.motion import PlaybackEngine
    from firmware_emu.motion.project_format import load_project
    from motions import default_motion_path

    motion_set, _ = load_project(default_motion_path())
    pages = sorted(motion_set.commands.values())

    class Counted(dict):
        hits = 0

        def get(self, key, default=None):  # noqa: ANN001, ANN202
            got = super().get(key, default)
            Counted.hits += got is not None
            return got

    fast, slow = PlaybackEngine(motion_set), PlaybackEngine(motion_set)
    fast._hops = Counted()
    r = random.Random(5)
    for tick in range(30_000):
        x = r.random()
        # Pages 1 and 2 (one step each) often: a halt then lands on a step whose successor was seen.
        page, count = r.choice(pages + [1, 1, 2, 2]), r.choice([0, 1, 2, 5])
        halt_at = r.random() < 0.5
        for engine in (fast, slow):
            if not engine.busy and x < 0.2:
                engine.play(page, count)
            elif engine.busy and x < 0.0015:
                engine.stop()
            elif engine.busy and x < 0.01 and halt_at:
                engine.halt()
            elif not engine.busy and 0.2 <= x < 0.3:
                engine.sync_positions({j: 300 + (tick * j) % 400 for j in motion_set.joints})
        a, b = fast.tick_row(), slow.tick_row()
        slow._hops.clear()
        assert (a is None) == (b is None)
        if a is not None:
            assert a.tobytes() == b.tobytes(), tick
        assert fast.pop_events() == slow.pop_events()
        assert (fast._target is None) == (slow._target is None)
        if fast._target is not None:
            assert fast._target.tobytes() == slow._target.tobytes()
            assert fast._velocity.tobytes() == slow._velocity.tobytes()
    assert Counted.hits > 1000  # many steps came from the step before


def test_a_sleeper_woken_is_taken_back_into_the_step_only_by_its_own_bus():
    """`ServoBus._woken` looks the servo up in a set of the bus's servos (by identity) instead of scanning the
    list: a sleeper taken off the bus (and the bus reindexed) and then woken stays out of that bus's step, one
    still on it comes back, exactly as the scan over `servos` says, and the bus steps only its own."""
    bus = ServoBus.humanoid()
    for _ in range(50):
        bus.advance(8000)
    assert all(s._sleep_bus is bus for s in bus.servos)  # all asleep at rest
    gone = bus.servos[3]
    bus.servos.remove(gone)
    bus.reindex()
    woken = [gone, *bus.servos[:5]]
    for s in woken:
        s.write(ct.TORQUE_ENABLE, b"\x01")  # a table write wakes it
        s.write(ct.GOAL_POSITION, dx.u16(300))
    assert bus._awake == [s for s in woken if any(s is t for t in bus.servos)]
    bus.advance(8000)
    assert gone.position == 512.0  # not stepped by a bus it is no longer on
    assert all(s.position < 512.0 for s in bus.servos[:5])  # stepped towards their goals


def test_engines_sharing_their_plans_play_what_engines_of_their_own_play():
    """Three engines given one `SharedPlans` (two with the same offsets, sharing a shelf, and one with other
    offsets, which must not) against three engines planning alone, each pair driven by its own random script of
    plays, stops, halts and resynchronisations: the same rows, targets, velocities and events, and the two on the
    shared shelf planned fewer steps between them than their twins did."""
    from firmware_emu.motion import PlaybackEngine
    from firmware_emu.motion.playback import SharedPlans
    from firmware_emu.motion.project_format import load_project
    from motions import default_motion_path

    motion_set, _ = load_project(default_motion_path())
    pages = sorted(motion_set.commands.values())
    walks = [motion_set.commands["forward"], motion_set.commands["turn_left"]]
    shared = SharedPlans()
    offsets = [{}, {}, {j: (7 * j) % 11 - 5 for j in motion_set.joints}]
    fast = [PlaybackEngine(motion_set, offsets=o, shared=shared) for o in offsets]
    slow = [PlaybackEngine(motion_set, offsets=o) for o in offsets]
    planned = {"fast": 0, "slow": 0}
    for engines, name in ((fast, "fast"), (slow, "slow")):
        for e in engines[:2]:
            plan = e._plan_step

            def counted(*args, _plan=plan, _name=name):  # noqa: ANN002, ANN202
                planned[_name] += 1
                return _plan(*args)

            e._plan_step = counted
    scripts = [random.Random(k) for k in range(3)]
    for tick in range(20_000):
        for k, r in enumerate(scripts):
            x = r.random()
            page, count = r.choice(pages + walks * 4), r.choice([0, 1, 2, 5])
            for engine in (fast[k], slow[k]):
                if not engine.busy and x < 0.2:
                    engine.play(page, count)
                elif engine.busy and x < 0.002:
                    engine.stop()
                elif engine.busy and x < 0.003:
                    engine.halt()
                elif not engine.busy and 0.2 <= x < 0.25:
                    engine.sync_positions({j: 400 + (tick * j) % 200 for j in motion_set.joints})
            a, b = fast[k].tick_row(), slow[k].tick_row()
            assert (a is None) == (b is None)
            if a is not None:
                assert a.tobytes() == b.tobytes(), (tick, k)
            assert fast[k].pop_events() == slow[k].pop_events()
            assert (fast[k]._target is None) == (slow[k]._target is None)
            if fast[k]._target is not None:
                assert fast[k]._target.tobytes() == slow[k]._target.tobytes()
                assert fast[k]._velocity.tobytes() == slow[k]._velocity.tobytes()
    assert fast[0]._plans is fast[1]._plans and fast[2]._plans is not fast[0]._plans
    assert planned["fast"] < 0.8 * planned["slow"], planned  # steps one engine planned served the other
