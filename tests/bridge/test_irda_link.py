"""The phone <-> MCP2150 link end to end over a real pty pair, pumped in virtual time, with seeded wire faults."""

from __future__ import annotations

import pytest

from bridge import phonelink
from bridge.irda.faults import WireFaults
from bridge.irda.link import IrdaPair, Mcp2150Link, PhoneLink
from bridge.ports import pty_pair


@pytest.fixture
def make_pair():
    pairs = []

    def make(**kw) -> IrdaPair:
        pair = IrdaPair(**kw)
        pairs.append(pair)
        return pair

    yield make
    for pair in pairs:
        pair.close()


def connect(pair: IrdaPair, limit_us: int = 10_000_000) -> int:
    t = 0
    while not (pair.phone.connected and pair.chip.connected):
        assert t < limit_us, "link never came up"
        pair.pump(t)
        t += 1000
    return t


def exchange(pair: IrdaPair, down: list, up: list, t: int, limit_us: int = 120_000_000):
    """Send `down` from the phone and `up` from the controller (respecting CTS); run until all arrive."""
    for m in down:
        pair.phone.send(m.encode())
    parser = phonelink.MessageParser()
    got_down, got_up, i = [], [], 0
    end = t + limit_us
    while (len(got_down) < len(down) or len(got_up) < len(up)) and t < end:
        while i < len(up) and pair.host.cts and pair.host.cd:
            pair.host.write(up[i].encode())
            i += 1
        pair.pump(t)
        t += 1000
        got_down += parser.feed(pair.host.read())
        got_up += pair.phone.messages()
    return got_down, got_up, t


def test_messages_cross_both_ways_over_a_pty(make_pair):
    pair = make_pair(seed=1)
    t = connect(pair)
    assert pair.host.cd and pair.phone.station.params.baud == 115200
    down = [phonelink.play(i, page=10 + i, count=2) for i in range(5)]
    down.append(phonelink.flash_write(9, 0, bytes(range(256)) * 3))
    up = [phonelink.motion_done(3, page=12, result=phonelink.MotionResult.COMPLETED, steps=2)]
    got_down, got_up, _ = exchange(pair, down, up, t)
    assert got_down == down and got_up == up


def test_controller_sees_bytes_in_bursts_of_at_most_64(make_pair):
    pair = make_pair(seed=2)
    t = connect(pair)
    pair.phone.send(bytes(range(200)))
    bursts = []
    for step in range(200):
        pair.pump(t + step * 1000)
        while pair.host.in_waiting:
            bursts.append(pair.host.read(1000))
    assert b"".join(bursts) == bytes(range(200))
    assert max(len(b) for b in bursts) <= 64 and len(bursts) >= 4


@pytest.mark.parametrize("window", [1, 7])
def test_ber_1e3_with_bursts_delivers_every_message_exactly_once_in_order(make_pair, window):
    faults = WireFaults(seed=11, ber=1e-3, burst_rate=2e-4, burst_len=(2, 12))
    pair = make_pair(seed=3, faults=faults, chip_options={"window": window})
    t = connect(pair)
    down = [phonelink.play(i % 256, page=i, count=1) for i in range(120)]
    down += [phonelink.flash_write(i, i * 500, bytes([i]) * 500) for i in range(4)]
    up = [phonelink.motion_done(i % 256, i, phonelink.MotionResult.COMPLETED, 1) for i in range(120)]
    got_down, got_up, t = exchange(pair, down, up, t)
    assert got_down == down  # exactly once, in order: no loss, no duplicate
    assert got_up == up
    phone, chip = pair.phone.counters, pair.chip.counters
    assert faults.counters.bits_flipped > 0 and faults.counters.bursts > 0
    assert pair.phone.rx.counters.rx_crc_errors > 0 and pair.chip.rx.counters.rx_crc_errors > 0
    assert phone.retransmissions > 0 and chip.retransmissions > 0
    assert phone.f_timer_expiries > 0
    if window == 7:
        assert chip.rej_sent > 0 and phone.rej_received > 0
    assert phone.link_lost == chip.link_lost == 0
    assert pair.host.counters.host_dropped_link_down == 0


def test_cut_longer_than_link_disconnect_time_is_reported_at_both_ends_and_link_returns(make_pair):
    faults = WireFaults(seed=5)
    pair = make_pair(seed=4, faults=faults)
    t = connect(pair)
    pair.phone.pop_events()
    cd_changes = []
    pair.host.on_cd_change = cd_changes.append
    faults.cut()
    cut_at = t
    ldt = pair.phone.station.params.link_disconnect_us
    for _ in range(ldt // 1000 + 500):
        pair.pump(t)
        t += 1000
    assert not pair.phone.connected and not pair.chip.connected and not pair.host.cd
    (down,) = pair.phone.pop_events()
    assert down.kind == "down" and "link-disconnect" in down.reason
    assert ldt - 20_000 <= down.t_us - cut_at <= ldt + 20_000
    assert cd_changes == [False]
    # while the link is down the controller's writes go nowhere, and are counted
    pair.host.write(b"into the void")
    assert pair.host.counters.host_dropped_link_down == len(b"into the void")
    faults.restore()
    restored_at = t
    while not (pair.phone.connected and pair.chip.connected) and t < restored_at + 3_000_000:
        pair.pump(t)
        t += 1000
    assert pair.phone.connected and pair.host.cd
    assert t - restored_at <= 1_000_000  # the phone keeps discovering while the link is down
    assert [e.kind for e in pair.phone.pop_events()] == ["up"]
    assert cd_changes == [False, True]
    assert pair.phone.counters.link_lost == 1 and pair.chip.counters.link_lost == 1
    got_down, got_up, _ = exchange(pair, [phonelink.hello(1)], [phonelink.ack(1, 1)], t)
    assert got_down == [phonelink.hello(1)] and got_up == [phonelink.ack(1, 1)]


def test_cut_shorter_than_link_disconnect_time_is_ridden_out(make_pair):
    faults = WireFaults(seed=6)
    pair = make_pair(seed=5, faults=faults)
    t = connect(pair)
    down = [phonelink.play(i, i, 1) for i in range(30)]
    for m in down[:10]:
        pair.phone.send(m.encode())
    pair.run(t, t + 20_000)
    t += 20_000
    faults.cut()
    for m in down[10:]:
        pair.phone.send(m.encode())
    pair.run(t, t + 1_500_000)  # half the 3 s link-disconnect time
    t += 1_500_000
    faults.restore()
    pair.run(t, t + 1_000_000)
    assert phonelink.MessageParser().feed(pair.host.read()) == down
    assert pair.phone.connected and pair.chip.connected
    assert pair.phone.counters.link_lost == pair.chip.counters.link_lost == 0
    assert pair.phone.counters.f_timer_expiries > 0 and faults.counters.bytes_cut > 0


def test_same_seed_same_run(make_pair):
    def run(seed):
        faults = WireFaults(seed=seed, ber=2e-3, burst_rate=1e-4)
        pair = make_pair(seed=seed, faults=faults, chip_options={"turnaround_us": (1000, 20_000)})
        t = connect(pair)
        down = [phonelink.play(i, i, 1) for i in range(40)]
        _, _, t = exchange(pair, down, [], t)
        return t, pair.phone.counters, pair.chip.counters, faults.counters

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_paced_link_takes_as_long_as_the_baud_rate_says(make_pair):
    pair = make_pair(seed=6, paced=True, chip_options={"ir_bauds": (9600,), "uart_baud": 9600})
    t = connect(pair)
    assert pair.phone.station.params.baud == 9600
    payload = bytes(640)
    start = t
    got = bytearray()
    pair.phone.send(payload)
    while len(got) < len(payload):
        pair.pump(t)
        t += 1000
        got += pair.host.read()
    elapsed = t - start
    wire_time = len(payload) * 10 * 1_000_000 // 9600  # 667 ms of data bits alone
    assert got == payload and elapsed > wire_time
    assert pair.chip.counters.retransmissions == 0


def test_unpaced_pty_link_is_much_faster_than_a_paced_one(make_pair):
    fast = make_pair(seed=7, chip_options={"ir_bauds": (9600,)})
    t = connect(fast)
    fast.phone.send(bytes(640))
    got, start = bytearray(), t
    while len(got) < 640:
        fast.pump(t)
        t += 1000
        got += fast.host.read()
    assert t - start < 640 * 10 * 1_000_000 // 9600


def test_endpoints_work_on_any_byte_stream_pair():
    a, b = pty_pair("p", "c")
    try:
        phone, chip = PhoneLink(a, seed=1), Mcp2150Link(b, seed=2)
        for t in range(0, 200_000, 1000):
            phone.pump(t)
            chip.pump(t)
        assert phone.connected and chip.host.cd
        assert phone.station.peer_nickname == "MCP2150" and chip.station.peer_nickname == "Nokia 5500"
    finally:
        a.close()
        b.close()


def test_in_memory_pair_behaves_like_the_pty(make_pair):
    pair = make_pair(seed=8, use_pty=False)
    t = connect(pair)
    got_down, _, _ = exchange(pair, [phonelink.status(1)], [], t)
    assert got_down == [phonelink.status(1)]


def test_bad_options_are_refused_with_a_reason():
    a, b = pty_pair("p", "c")
    try:
        with pytest.raises(ValueError, match="UART runs at one of"):
            Mcp2150Link(b, uart_baud=38400)
        with pytest.raises(ValueError, match="turnaround"):
            Mcp2150Link(b, turnaround_us=200_000)
        with pytest.raises(ValueError, match="data_size"):
            PhoneLink(a, data_size=100)
    finally:
        a.close()
        b.close()


def test_pumping_only_at_the_controller_tick_still_works(make_pair):
    """The lead may pump the link with the 8 ms controller tick instead of every millisecond."""
    pair = make_pair(seed=9, faults=WireFaults(seed=9, ber=5e-4))
    t = 0
    while not pair.phone.connected and t < 5_000_000:
        pair.pump(t)
        t += 8000
    down = [phonelink.play(i, i, 1) for i in range(40)]
    for m in down:
        pair.phone.send(m.encode())
    got = []
    parser = phonelink.MessageParser()
    while len(got) < len(down) and t < 60_000_000:
        pair.pump(t)
        t += 8000
        got += parser.feed(pair.host.read())
    assert got == down and pair.phone.counters.link_lost == 0


def test_line_noise_between_frames_does_not_break_the_link(make_pair):
    pair = make_pair(seed=10)
    t = connect(pair)
    phone_end, _ = pair.ends
    down = [phonelink.play(i, i, 1) for i in range(20)]
    parser = phonelink.MessageParser()
    got = []
    for i, m in enumerate(down):
        pair.phone.send(m.encode())
        phone_end.write(bytes([0xC1, 0x7D, 0x7D, 0x00, 0xC0, 0x12, 0xFF, i]))  # stray EOF, escapes, a BOF
        pair.run(t, t + 30_000)
        t += 30_000
        got += parser.feed(pair.host.read())
    pair.run(t, t + 1_000_000)
    got += parser.feed(pair.host.read())
    assert got == down and pair.phone.connected
    rx = pair.chip.rx.counters
    assert rx.rx_missed > 0 and rx.rx_escape_errors + rx.rx_aborted + rx.rx_noise_bytes > 0


def test_host_relay_carries_the_uart_to_a_pty_for_an_out_of_process_controller(make_pair):
    from bridge.irda.link import HostRelay

    pair = make_pair(seed=11)
    chip_side, controller_side = pty_pair("mcp2150-uart", "controller")
    try:
        relay = HostRelay(pair.host, chip_side)
        controller_side.write(b"too early")  # link still down: lost, as on the chip
        t = 0
        while not pair.phone.connected:
            pair.pump(t)
            relay.pump()
            t += 1000
        assert pair.host.counters.host_dropped_link_down == len(b"too early")
        pair.phone.send_message(phonelink.hello(1))
        controller_side.write(phonelink.ack(1, 1).encode())
        got_ctl = bytearray()
        for _ in range(100):
            pair.pump(t)
            relay.pump()
            t += 1000
            got_ctl += controller_side.drain()
        assert phonelink.MessageParser().feed(bytes(got_ctl)) == [phonelink.hello(1)]
        assert pair.phone.messages() == [phonelink.ack(1, 1)]
    finally:
        chip_side.close()
        controller_side.close()
