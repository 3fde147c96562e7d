"""L2CAP in wall time (no VirtualClock, as in a multi-process run), plus a misbehaving peer forging frames."""

from __future__ import annotations

import threading
import time

import pytest

from bridge.l2cap import BluetoothDevice, Connected, Disconnected, PeerLost, SduReceived
from bridge.l2cap import constants as c
from bridge.l2cap import frames as f
from bridge.zenoh_conf import linked_sessions

A, B = "00:00:00:00:00:0A", "00:00:00:00:00:0B"
PSM = 0x1001
GUARD_S = 20.0  # hang guard only


def pump(devs, until, seen):
    deadline = time.monotonic() + GUARD_S
    while time.monotonic() < deadline:
        for d in devs:
            seen.extend((d.name, e) for e in d.poll())
        if until():
            return
        time.sleep(0.0005)
    raise AssertionError(f"condition not reached within {GUARD_S} s guard: {seen}")


@pytest.fixture
def pair():
    before = set(threading.enumerate())
    with linked_sessions(3) as sessions:
        a = BluetoothDevice("alpha", A, sessions[0], seed=1, realm="wall")
        b = BluetoothDevice("beta", B, sessions[1], seed=2, realm="wall")
        seen: list = []
        try:
            b.listen(PSM, mtu=64)
            pump([a, b], lambda: B in a.peers and A in b.peers, seen)
            t0 = time.monotonic()
            ch = a.connect(B, PSM)
            pump([a, b], lambda: sum(isinstance(e, Connected) for _, e in seen) == 2, seen)
            paging_s = time.monotonic() - t0
            ch_b = next(e.channel for n, e in seen if n == "beta" and isinstance(e, Connected))
            yield a, b, ch, ch_b, sessions[2], paging_s
        finally:
            a.close()
            b.close()
    deadline = time.monotonic() + 5
    while [t for t in threading.enumerate() if t not in before] and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [t for t in threading.enumerate() if t not in before] == []


def test_wall_time_paging_mtu_and_shaped_latency(pair):
    a, b, ch, ch_b, _raw, paging_s = pair
    assert paging_s >= c.PAGING_MIN_US / 1e6
    assert ch.outgoing_mtu == 64 and ch_b.outgoing_mtu == c.DEFAULT_MTU
    seen: list = []
    t0 = time.monotonic()
    ch.send(b"ping")
    pump([a, b], lambda: any(isinstance(e, SduReceived) for _, e in seen), seen)
    one_way_s = time.monotonic() - t0
    assert one_way_s >= a.model.host_latency_us / 1e6  # the shaper, not Zenoh's ~50 us, sets the latency
    (rx,) = [e for n, e in seen if isinstance(e, SduReceived)]
    assert rx.channel is ch_b and rx.data == b"ping"


def test_wall_time_close_reports_at_peer(pair):
    a, b, ch, ch_b, _raw, _ = pair
    seen: list = []
    b.close()
    pump([a], lambda: any(isinstance(e, PeerLost) for _, e in seen), seen)
    (disc,) = [e for _, e in seen if isinstance(e, Disconnected)]
    assert disc.channel is ch and disc.reason == c.KErrL2PeerDisconnected


def forge(raw, src, dst, body, seq=10_000):
    env = f.Envelope(f.KIND_RADIO, src, dst, seq, 0, body)
    raw.put("maslam/bt/wall/rx/" + dst.replace(":", ""), env.encode())


def test_forged_frames_are_counted_and_dropped(pair):
    a, b, ch, ch_b, raw, _ = pair
    # B's channel accepts 64 bytes: a 65-byte SDU "from A" violates B's MTU.
    forge(raw, A, B, f.basic_frame(ch_b.local_cid, b"x" * 65), seq=10_000)
    forge(raw, A, B, f.basic_frame(0x0999, b"to nowhere"), seq=10_001)
    forge(raw, A, B, f.basic_frame(c.SIGNALLING_CID, bytes.fromhex("7f010000")), seq=10_002)
    forge(raw, A, B, b"\x09\x00\x40\x00", seq=10_003)  # length field lies
    forge(raw, "00:00:00:00:00:77", B, f.basic_frame(ch_b.local_cid, b"stranger"), seq=0)
    seen: list = []
    counters = b.counters
    pump([a, b], lambda: counters.oversize_sdus_dropped and counters.unknown_cid and counters.malformed_frames >= 2
         and counters.from_unknown_peer, seen)
    assert [e for _, e in seen if isinstance(e, SduReceived)] == []
    ch.send(b"still fine")
    pump([a, b], lambda: any(isinstance(e, SduReceived) for _, e in seen), seen)
    assert [e.data for _, e in seen if isinstance(e, SduReceived)] == [b"still fine"]
