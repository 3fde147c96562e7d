"""L2CAP over real Zenoh sessions, in virtual time (single process): behaviour, shaping, range, determinism."""

from __future__ import annotations

import threading
import time

import pytest

from bridge.l2cap import (
    BluetoothDevice,
    Connected,
    ConnectFailed,
    Disconnected,
    L2capError,
    LinkModel,
    PeerFound,
    PeerLost,
    SduReceived,
    VirtualSyncError,
)
from bridge.l2cap import constants as c
from bridge.zenoh_conf import linked_sessions, open_session
from world.clock import VirtualClock

A, B, C = "00:00:00:00:00:0A", "00:00:00:00:00:0B", "00:00:00:00:00:0C"
PSM = 0x1001
S = 1_000_000


def wait_threads_gone(before: set[threading.Thread]) -> list[threading.Thread]:
    """Zenoh's callback threads end shortly after their subscriber/session closes; give them a bounded moment."""
    deadline = time.monotonic() + 5.0
    while True:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not extra or time.monotonic() > deadline:
            return extra


@pytest.fixture
def net():
    """Three linked sessions, one VirtualClock, and a factory for devices; everything closed and checked after."""
    before = set(threading.enumerate())
    clock = VirtualClock()
    devices: list[BluetoothDevice] = []
    with linked_sessions(3) as sessions:

        def make(name: str, addr: str, index: int, **kw) -> BluetoothDevice:
            dev = BluetoothDevice(name, addr, sessions[index], clock=clock, **kw)
            devices.append(dev)
            return dev

        yield clock, make, sessions
        for dev in devices:
            dev.close()
    assert all(s.is_closed() for s in sessions)
    assert wait_threads_gone(before) == []


def run(clock: VirtualClock, until_us: int, *devices: BluetoothDevice) -> dict[str, list]:
    clock.run_until(until_us)
    return {d.name: d.poll() for d in devices}


def only(events, kind):
    return [e for e in events if isinstance(e, kind)]


def open_pair(clock, make, mtu_a=c.DEFAULT_MTU, mtu_b=c.DEFAULT_MTU, model=None):
    kw = {} if model is None else {"link_model": model}
    a = make("alpha", A, 0, seed=1, **kw)
    b = make("beta", B, 1, seed=2, **kw)
    b.listen(PSM, mtu=mtu_b)
    ch = a.connect(B, PSM, mtu=mtu_a)
    ev = run(clock, clock.now_us + 3 * S, a, b)
    (ca,) = only(ev["alpha"], Connected)
    (cb,) = only(ev["beta"], Connected)
    assert ca.channel is ch
    return a, b, ca.channel, cb.channel, ca.t_us


def test_psm_and_mtu_validation(net):
    clock, make, _ = net
    a = make("alpha", A, 0)
    for bad in (0x0001, 0x1000, 0x1002, 0x1101, 0x10000, -3):
        with pytest.raises(L2capError) as err:
            a.listen(bad)
        assert err.value.code == c.KErrArgument
    with pytest.raises(L2capError) as err:
        a.connect(B, PSM, mtu=47)
    assert err.value.code == c.KErrArgument
    with pytest.raises(L2capError) as err:
        a.connect("00:00:00:00:00", PSM)
    assert err.value.code == c.KErrArgument
    a.listen(0x1003)
    with pytest.raises(L2capError) as err:
        a.listen(0x1003)
    assert err.value.code == c.KErrInUse


def test_presence_and_mtu_negotiated_per_direction(net):
    clock, make, _ = net
    a, b, ch_a, ch_b, _t = open_pair(clock, make, mtu_a=500, mtu_b=100)
    assert ch_a.incoming_mtu == 500 and ch_a.outgoing_mtu == 100
    assert ch_a.best_outgoing_mtu == 100 and ch_b.best_outgoing_mtu == 500
    assert ch_b.incoming_mtu == 100 and ch_b.outgoing_mtu == 500
    assert ch_b.incoming and not ch_a.incoming
    assert ch_a.local_cid >= c.FIRST_DYNAMIC_CID and ch_b.local_cid >= c.FIRST_DYNAMIC_CID
    assert ch_a.remote_cid == ch_b.local_cid and ch_b.remote_cid == ch_a.local_cid
    assert a.peers == {B: "beta"} and b.peers == {A: "alpha"}


def test_paging_delay_in_virtual_time_and_no_second_page(net):
    clock, make, _ = net
    a, b, ch, _cb, t_connected = open_pair(clock, make)
    assert c.PAGING_MIN_US <= t_connected <= c.PAGING_MAX_US + 100_000
    b.listen(0x1005)
    start = clock.now_us
    a.connect(B, 0x1005)
    ev = run(clock, start + S, a, b)
    (second,) = only(ev["alpha"], Connected)
    assert second.t_us - start < 100_000  # the ACL link exists: signalling only, no paging


def test_sdu_over_peer_mtu_refused_with_kerr_too_big(net):
    clock, make, _ = net
    a, b, ch, ch_b, _ = open_pair(clock, make, mtu_b=100)
    ch.send(b"x" * 100)
    with pytest.raises(L2capError) as err:
        ch.send(b"x" * 101)
    assert err.value.code == c.KErrTooBig == -40
    ch_b.send(b"y" * 672)
    with pytest.raises(L2capError):
        ch_b.send(b"y" * 673)
    ev = run(clock, clock.now_us + S, a, b)
    assert [e.data for e in only(ev["beta"], SduReceived)] == [b"x" * 100]
    assert [e.data for e in only(ev["alpha"], SduReceived)] == [b"y" * 672]


def test_message_boundaries_and_order_preserved(net):
    clock, make, _ = net
    a, b, ch, _cb, _ = open_pair(clock, make)
    sizes = [0, 1, 48, 339, 340, 667, 668, 672, 2, 500]
    sent = [bytes([i]) * n for i, n in enumerate(sizes)]
    for sdu in sent:
        ch.send(sdu)
    ev = run(clock, clock.now_us + S, a, b)
    got = only(ev["beta"], SduReceived)
    assert [e.data for e in got] == sent
    assert [e.t_us for e in got] == sorted(e.t_us for e in got)


def test_send_before_open_and_after_close(net):
    clock, make, _ = net
    a = make("alpha", A, 0)
    b = make("beta", B, 1)
    b.listen(PSM)
    ch = a.connect(B, PSM)
    with pytest.raises(L2capError) as err:
        ch.send(b"early")
    assert err.value.code == c.KErrNotReady
    run(clock, 3 * S, a, b)
    ch.close()
    with pytest.raises(L2capError) as err:
        ch.send(b"late")
    assert err.value.code == c.KErrDisconnected
    ev = run(clock, 4 * S, a, b)
    (disc,) = only(ev["beta"], Disconnected)
    assert disc.reason == c.KErrL2PeerDisconnected


def test_unknown_psm_and_absent_device(net):
    clock, make, _ = net
    a = make("alpha", A, 0)
    b = make("beta", B, 1)
    refused = a.connect(B, 0x1007)
    nobody = a.connect("00:00:00:00:00:99", PSM)
    ev = run(clock, 10 * S, a, b)
    fails = {e.channel.peer: e for e in only(ev["alpha"], ConnectFailed)}
    assert fails[B].error == c.KErrCouldNotConnect and fails[B].channel is refused
    assert fails["00:00:00:00:00:99"].error == c.KErrHCIPageTimeout and fails["00:00:00:00:00:99"].channel is nobody
    assert c.PAGE_TIMEOUT_US <= fails["00:00:00:00:00:99"].t_us <= c.PAGE_TIMEOUT_US + 200_000


def throughput_bps(clock, make, rate, sdu):
    model = LinkModel(rate=rate, jitter_us=0)
    a, b, ch, _cb, _ = open_pair(clock, make, mtu_a=sdu, mtu_b=sdu, model=model)
    start = clock.now_us
    n = 200
    for _ in range(n):
        ch.send(b"z" * sdu)
    ev = run(clock, start + 10 * S, a, b)
    got = only(ev["beta"], SduReceived)
    assert len(got) == n
    span = got[-1].t_us - start - model.host_latency_us
    return n * sdu * 8 / (span / S)


@pytest.mark.parametrize(
    "rate, sdu, low, high",
    [
        ("basic", 668, 700e3, 723.2e3),  # 668 + 4 header = two DH5 payloads: Symbian's "best" outbound MTU
        ("edr", 1017, 2.1e6, 2.18e6),  # one 3-DH5 packet per SDU
        ("edr", 668, 1.3e6, 1.45e6),  # a 672-byte PDU wastes a third of a 3-DH5: boundaries cost bandwidth
    ],
)
def test_bandwidth_shaping(net, rate, sdu, low, high):
    clock, make, _ = net
    assert low <= throughput_bps(clock, make, rate, sdu) <= high


def latencies(clock, make, distance, seed=1, n=60):
    model = LinkModel(jitter_us=0)
    a = make("alpha", A, 0, seed=seed, link_model=model, distance_m=lambda x, y: distance)
    b = make("beta", B, 1, seed=seed + 1, link_model=model, distance_m=lambda x, y: distance)
    b.listen(PSM)
    ch = a.connect(B, PSM)
    run(clock, clock.now_us + 3 * S, a, b)
    out = []
    for i in range(n):
        t0 = clock.now_us
        ch.send(bytes([i]) * 100)
        (e,) = only(run(clock, t0 + 2 * S, b)["beta"], SduReceived)
        out.append(e.t_us - t0)
    a.close()
    b.close()
    return out


def test_range_loss_shows_as_latency_not_loss(net):
    clock, make, _ = net
    near = latencies(clock, make, 1.0)
    assert len(set(near)) == 1  # no loss, no jitter: constant
    far = latencies(clock, make, 9.5, seed=5)  # two fresh devices on the same clock
    assert len(far) == 60  # nothing lost
    assert min(far) > near[0] and sum(far) / len(far) > 2 * near[0]


def test_out_of_range_holds_then_supervision_timeout(net):
    clock, make, _ = net
    where = {"d": 1.0}
    a = make("alpha", A, 0, distance_m=lambda x, y: where["d"])
    b = make("beta", B, 1, distance_m=lambda x, y: where["d"])
    b.listen(PSM)
    ch = a.connect(B, PSM)
    run(clock, 3 * S, a, b)
    # Out of range for 5 s: the SDU waits in the baseband and arrives after the link comes back.
    where["d"] = 15.0
    ch.send(b"held")
    ev = run(clock, 8 * S, a, b)
    assert only(ev["beta"], SduReceived) == []
    where["d"] = 2.0
    ev = run(clock, 9 * S, a, b)
    (got,) = only(ev["beta"], SduReceived)
    assert got.data == b"held" and 8 * S <= got.t_us < 8 * S + 200_000
    assert a.counters.frames_held_out_of_range == 1
    # Out of range for good: both ends drop the link after the 20 s supervision timeout.
    where["d"] = 30.0
    lost_at = clock.now_us
    ev = run(clock, lost_at + 25 * S, a, b)
    for name in ("alpha", "beta"):
        (disc,) = only(ev[name], Disconnected)
        assert disc.reason == c.KErrHCILinkDisconnection
        # last heard at the last range check (every 100 ms) before the move
        assert c.LINK_SUPERVISION_TIMEOUT_US - 100_000 <= disc.t_us - lost_at <= c.LINK_SUPERVISION_TIMEOUT_US + 100_000
    with pytest.raises(L2capError):
        ch.send(b"gone")


def scenario(seed: int) -> list[tuple]:
    """Three devices, traffic both ways, lossy distance, a late joiner and a leaver: a trace of every event."""
    clock = VirtualClock()
    trace = []
    with linked_sessions(3) as sessions:
        dist = lambda x, y: 8.5  # noqa: E731 - lossy but in range
        devs = [
            BluetoothDevice(f"r{i}", addr, sessions[i], clock=clock, seed=seed + i, distance_m=dist)
            for i, addr in enumerate((A, B))
        ]
        for d in devs:
            d.listen(PSM)
        ch = devs[0].connect(B, PSM)
        clock.run_until(3 * S)
        late = BluetoothDevice("late", C, sessions[2], clock=clock, seed=seed + 9, distance_m=dist)
        devs.append(late)
        late.connect(A, PSM)
        for i in range(30):
            clock.schedule_at(3 * S + i * 20_000, lambda i=i: ch.send(bytes([i]) * (10 + 20 * i)))
        clock.run_until(6 * S)
        devs[1].close()
        clock.run_until(7 * S)
        for d in devs:
            for e in d.poll():
                data = getattr(e, "data", None)
                trace.append((d.name, type(e).__name__, e.t_us, data))
            d.close()
    return trace


def test_same_seed_same_run_different_seed_different_run():
    first, second, other = scenario(7), scenario(7), scenario(8)
    assert first == second
    assert [t[2] for t in first] != [t[2] for t in other]
    kinds = {(t[0], t[1]) for t in first}
    assert ("r0", "PeerFound") in kinds and ("late", "Connected") in kinds and ("r0", "PeerLost") in kinds
    assert sum(1 for t in first if t[0] == "r1" and t[1] == "SduReceived") == 30


def test_late_joiner_and_leaver_seen_in_virtual_time(net):
    clock, make, _ = net
    a = make("alpha", A, 0)
    ev = run(clock, 5 * S, a)
    assert only(ev["alpha"], PeerFound) == []
    b = make("beta", B, 1)
    ev = run(clock, 5 * S + 1, a, b)
    assert [(e.addr, e.name, e.t_us) for e in only(ev["alpha"], PeerFound)] == [(B, "beta", 5 * S)]
    assert [(e.addr, e.t_us) for e in only(ev["beta"], PeerFound)] == [(A, 5 * S)]
    b.close()
    ev = run(clock, 6 * S, a)
    (lost,) = only(ev["alpha"], PeerLost)
    assert lost.addr == B and a.peers == {}


def test_peer_closing_disconnects_its_channels(net):
    clock, make, _ = net
    a, b, ch, _cb, _ = open_pair(clock, make)
    b.close()
    ev = run(clock, clock.now_us + S, a)
    (disc,) = only(ev["alpha"], Disconnected)
    assert disc.channel is ch and disc.reason == c.KErrL2PeerDisconnected
    assert only(ev["alpha"], PeerLost)[0].addr == B


def test_devices_sharing_one_session(net):
    clock, make, _ = net
    a = make("alpha", A, 0)
    b = make("beta", B, 0)
    b.listen(PSM)
    ch = a.connect(B, PSM)
    run(clock, 3 * S, a, b)
    ch.send(b"same session")
    ev = run(clock, 4 * S, a, b)
    assert [e.data for e in only(ev["beta"], SduReceived)] == [b"same session"]


def test_malformed_network_input_is_counted_not_fatal(net):
    clock, make, sessions = net
    a = make("alpha", A, 0)
    inbox = "maslam/bt/default/rx/" + A.replace(":", "")
    publisher = sessions[1].declare_publisher(inbox)
    deadline = time.monotonic() + 5  # the subscriber's declaration reaches the other session asynchronously
    while not publisher.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    for junk in (b"", b"MB", b"XX" + bytes(20), b"MB\x09" + bytes(20)):
        publisher.put(junk)
    publisher.undeclare()
    deadline = time.monotonic() + 5
    while a.counters.malformed_envelopes < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert a.counters.malformed_envelopes == 4
    run(clock, S, a)


def test_unlinked_sessions_fail_clearly_in_virtual_time():
    clock = VirtualClock()
    with open_session() as s1, open_session() as s2:  # never connected to each other
        a = BluetoothDevice("alpha", A, s1, clock=clock, release_timeout_s=0.2)
        b = BluetoothDevice("beta", B, s2, clock=clock, release_timeout_s=0.2)
        try:
            with pytest.raises(VirtualSyncError, match="did not arrive through Zenoh"):
                clock.run_until(1)
        finally:
            a.close()
            b.close()


def test_rebooted_device_with_same_address_reconnects(net):
    clock, make, _ = net
    a, b, ch, _cb, _ = open_pair(clock, make)
    ch.send(b"last words")
    a.close()
    ev = run(clock, clock.now_us + S, b)
    assert [type(e).__name__ for e in ev["beta"]] == ["SduReceived", "Disconnected", "PeerLost"]
    a2 = make("alpha", A, 0, seed=11)
    ch2 = a2.connect(B, PSM)
    ev = run(clock, clock.now_us + 3 * S, a2, b)
    assert [e.addr for e in only(ev["beta"], PeerFound)] == [A]
    assert only(ev["beta"], Connected)[0].channel.peer == A
    ch2.send(b"back again")
    ev = run(clock, clock.now_us + S, a2, b)
    assert [e.data for e in only(ev["beta"], SduReceived)] == [b"back again"]
