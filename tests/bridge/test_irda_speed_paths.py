"""The IrDA endpoints' per-tick shortcuts give what the general steps give: the same bytes on the wire and to the
controller, the same link events and counters, tick after tick (faults, outages and pacing included)."""

from __future__ import annotations

import random

import pytest

from bridge.irda.faults import WireFaults
from bridge.irda.irlap import MOD, SType, _Window, s_frame, s_frame_bytes
from bridge.irda.link import DATA_SIZE, HOST_RX_LIMIT, IrdaPair, read_wire


def _general_exchange(end, now_us: int) -> list:
    """`_Endpoint._exchange` as the general steps: read, feed every frame, run the timers, transmit, pop."""
    out: list[bytes] = []
    data = read_wire(end.wire)
    if data:
        for frame in end.rx.feed(data):
            out += end.station.feed(frame, now_us)
    out += end.station.tick(now_us)
    end._transmit(out, now_us)
    return end.station.pop_events()


def _general_phone_pump(phone, now_us: int) -> None:
    for event in _general_exchange(phone, now_us):
        phone.events.append(event)


def _general_chip_pump(chip, now_us: int) -> None:
    station, host = chip.station, chip.host
    host.advance(now_us)
    if chip._turnaround[0] != chip._turnaround[1]:
        station.timing.turnaround_us = int(chip._rng.integers(chip._turnaround[0], chip._turnaround[1] + 1))
    if station.connected:
        room = min(station.params.tx_window, station.tx_window_cap) * DATA_SIZE - len(station.pending)
        if room > 0 and host.pending_for_ir:
            station.send(host.take_for_ir(room))
    for event in _general_exchange(chip, now_us):
        host.set_cd(event.kind == "up")
    if station.received and host.in_waiting < HOST_RX_LIMIT:
        host.deliver(station.recv(), now_us)
    host.advance(now_us)


def _view(pair: IrdaPair) -> tuple:
    phone, chip = pair.phone, pair.chip
    return (phone.station.state, chip.station.state, phone.counters, chip.counters, phone.rx.counters,
            chip.rx.counters, chip.host.counters, phone.bytes_out, chip.bytes_out, chip.host.cd,
            bytes(phone.station.pending), bytes(chip.station.pending), phone.station.now, chip.station.now)


@pytest.mark.parametrize("paced,ber", [(False, 0.0), (False, 2e-4), (True, 0.0)])
def test_pumps_are_the_general_steps(paced: bool, ber: float) -> None:
    pairs = [IrdaPair(seed=4, use_pty=False, paced=paced, faults=WireFaults(seed=9, ber=ber) if ber else None,
                      chip_options={"turnaround_us": (2_000, 9_000)}) for _ in range(2)]
    fast, ref = pairs
    rng = random.Random(1)
    try:
        t = 0
        for tick in range(4000):
            if rng.random() < 0.05:  # the phone sends a command, the controller an answer
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 90)))
                for pair in pairs:
                    pair.phone.send(data)
            if rng.random() < 0.05:
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
                for pair in pairs:
                    pair.host.write(data)
            if tick in (1500, 2600):  # an outage long enough to lose the link, then the link back
                for pair in pairs:
                    pair.phone.disconnect()
            if tick in (1900, 2900):
                for pair in pairs:
                    pair.phone.connect()
            fast.pump(t)
            _general_phone_pump(ref.phone, t)
            _general_chip_pump(ref.chip, t)
            assert fast.phone.pop_events() == ref.phone.pop_events(), tick
            assert fast.phone.recv() == ref.phone.recv(), tick
            assert fast.host.read() == ref.host.read(), tick
            assert _view(fast) == _view(ref), tick
            t += 8000
        assert fast.phone.counters.bytes_delivered > 1000 and fast.chip.counters.bytes_delivered > 1000
        assert fast.phone.counters.connects >= 2
    finally:
        for pair in pairs:
            pair.close()


def test_supervisory_frame_bytes_are_the_frames_encoding():
    """`s_frame_bytes` (built once, what a poll or an idle answer puts on the wire) is the encoding of the
    `s_frame` it stands for, for every connection address, direction, kind and Nr."""
    for conn in range(128):
        for command in (False, True):
            for stype in SType:
                for nr in range(-1, MOD + 1):
                    frame = s_frame(conn, command, stype, nr, True)
                    assert s_frame_bytes(conn, command, stype, nr) == frame.encode()
                    assert frame.control & 0x01  # never counted as an I-frame


def test_an_ack_of_nothing_new_is_the_general_ack():
    """`_Window.ack` with Nr at the window's start returns at once: the same result and window as the general
    lines (drop k frames, move va, sent and high back by k), over random windows and every Nr."""

    def general(w: _Window, nr: int) -> int | None:
        k = (nr - w.va) % MOD
        if k > w.high:
            return None
        acked = sum(len(f) for f in w.frames[:k])
        del w.frames[:k]
        w.va = nr % MOD
        w.sent = max(0, w.sent - k)
        w.high -= k
        return acked

    rng = random.Random(3)
    quick = 0
    for _ in range(3000):
        frames = [bytes(rng.randrange(1, 60)) for _ in range(rng.randrange(0, 8))]
        high = rng.randrange(0, len(frames) + 1)
        sent = rng.randrange(0, high + 1)
        va = rng.randrange(MOD)
        nr = rng.choice([va, va + MOD, rng.randrange(-MOD, 2 * MOD)])
        windows = []
        for _ in range(2):
            w = _Window()
            w.va, w.frames, w.sent, w.high = va, list(frames), sent, high
            windows.append(w)
        fast, ref = windows
        quick += (nr - va) % MOD == 0
        assert fast.ack(nr) == general(ref, nr)
        assert (fast.va, fast.frames, fast.sent, fast.high) == (ref.va, ref.frames, ref.sent, ref.high)
    assert quick > 1000
