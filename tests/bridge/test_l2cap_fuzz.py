"""The device's protocol engine fed random frames from a known peer: never an exception, and still working after."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge.l2cap import BluetoothDevice, Connected, SduReceived
from bridge.l2cap import frames as f
from bridge.zenoh_conf import linked_sessions
from world.clock import VirtualClock

A, B = "00:00:00:00:00:0A", "00:00:00:00:00:0B"
PSM = 0x1001


@pytest.fixture(scope="module")
def pair():
    clock = VirtualClock()
    with linked_sessions(2) as sessions:
        a = BluetoothDevice("alpha", A, sessions[0], clock=clock, seed=1)
        b = BluetoothDevice("beta", B, sessions[1], clock=clock, seed=2)
        b.listen(PSM)
        try:
            yield clock, a, b
        finally:
            a.close()
            b.close()


cid = st.one_of(st.sampled_from([0x0001, 0x0040, 0x0041, 0x0042]), st.integers(0, 0xFFFF))
small = st.integers(0, 0xFFFF)
ident = st.integers(1, 255)
command = st.one_of(
    st.builds(f.ConnectionReq, ident, st.sampled_from([PSM, 0x1003, 0x0001]), cid),
    st.builds(f.ConnectionRsp, ident, cid, cid, st.integers(0, 5), st.integers(0, 2)),
    st.builds(f.ConfigureReq, ident, cid, st.none() | small),
    st.builds(f.ConfigureRsp, ident, cid, st.integers(0, 4), st.none() | small),
    st.builds(f.DisconnectionReq, ident, cid, cid),
    st.builds(f.DisconnectionRsp, ident, cid, cid),
    st.builds(f.CommandReject, ident, st.integers(0, 2)),
)
body = st.one_of(
    command.map(lambda cmd: f.basic_frame(0x0001, f.encode_command(cmd))),
    st.builds(f.basic_frame, cid, st.binary(max_size=700)),
    st.binary(max_size=30),
)
envelope = st.builds(
    lambda kind, seq, b: f.Envelope(kind, A, B, seq, 0, b).encode(),
    st.sampled_from([f.KIND_RADIO, f.KIND_RADIO, f.KIND_RADIO, f.KIND_DETACH]),
    st.integers(0, 2**32 - 1),
    body,
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.one_of(envelope, st.binary(max_size=40)), min_size=1, max_size=12))
def test_random_frames_never_break_the_device(pair, datas):
    clock, a, b = pair
    if A not in b.peers:
        clock.run_until(clock.now_us + 1)
    for data in datas:
        try:
            f.Envelope.decode(data)
            bad = 0
        except f.FrameError:
            bad = 1
        before = b.counters.malformed_envelopes
        b.feed(data)  # as if released from A
        assert b.counters.malformed_envelopes == before + bad, "a malformed envelope is counted, a good one is not"
    clock.run_until(clock.now_us + 200_000)
    a.poll()
    b.poll()


def test_still_works_after_the_fuzzing(pair):
    clock, a, b = pair
    ch = a.connect(B, PSM)
    clock.run_until(clock.now_us + 3_000_000)
    assert any(isinstance(e, Connected) and e.channel is ch for e in a.poll())
    b.poll()
    ch.send(b"after")
    clock.run_until(clock.now_us + 1_000_000)
    assert [e.data for e in b.poll() if isinstance(e, SduReceived)] == [b"after"]
