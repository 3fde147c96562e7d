"""IrLAP engines driven frame by frame in virtual time (no wire): set-up, data transfer, recovery, teardown."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.irda import irlap
from bridge.irda.irlap import (
    Frame,
    FrameError,
    Primary,
    PrimaryState,
    Qos,
    Secondary,
    SecondaryState,
    SecondaryTiming,
    SType,
    UType,
)

PRIMARY_ADDR = 0x11223344
SECONDARY_ADDR = 0x55667788


class Air:
    """Carries frames between the two stations, one step of latency, with an optional drop rule and a log."""

    def __init__(self, pri: Primary, sec: Secondary, drop=None) -> None:
        self.pri, self.sec = pri, sec
        self.drop = drop or (lambda direction, frame, t: False)
        self.to_pri: list[bytes] = []
        self.log: list[tuple[int, str, Frame]] = []

    def run(self, start_us: int, end_us: int, step_us: int = 1000) -> None:
        for t in range(start_us, end_us, step_us):
            out = []
            for f in self.to_pri:
                out += self.pri.feed(f, t)
            out += self.pri.tick(t)
            to_sec = self._carry("p>s", out, t)
            out = []
            for f in to_sec:
                out += self.sec.feed(f, t)
            out += self.sec.tick(t)
            self.to_pri = self._carry("s>p", out, t)

    def _carry(self, direction: str, frames: list[bytes], t: int) -> list[bytes]:
        kept = []
        for raw in frames:
            frame = irlap.parse_frame(raw)
            self.log.append((t, direction, frame))
            if not self.drop(direction, frame, t):
                kept.append(raw)
        return kept


def stations(sec_window: int = 7, ldt_s: int = 3, turnaround_us: int = 2000) -> tuple[Primary, Secondary]:
    pri = Primary(PRIMARY_ADDR, "phone", Qos.station(link_disconnect_s=ldt_s))
    sec = Secondary(SECONDARY_ADDR, "chip", Qos.station(data_size=64, window=sec_window, max_turnaround_ms=100,
                                                          link_disconnect_s=40),
                    timing=SecondaryTiming(turnaround_us))
    return pri, sec


def connected(**kw) -> tuple[Primary, Secondary, Air]:
    pri, sec = stations(**kw)
    sec.tx_data_cap = 64  # as the MCP2150
    air = Air(pri, sec)
    air.run(0, 100_000)
    assert pri.connected and sec.connected
    return pri, sec, air


# frame formats --------------------------------------------------------------------------------------------------

def test_control_bytes_match_the_spec_values():
    assert irlap.i_frame(1, True, ns=3, nr=5, pf=True, info=b"").control == 0xB6
    assert irlap.s_frame(1, False, SType.REJ, nr=2, pf=True).control == 0x59
    assert irlap.u_frame(0x7F, True, UType.SNRM, True).control == 0x93
    assert irlap.u_frame(0x7F, True, UType.XID_CMD, True).encode()[:2] == b"\xff\x3f"
    assert irlap.u_frame(0x7F, False, UType.XID_RSP, True).encode()[0] == 0xFE


def test_parse_frame_fields_round_trip():
    f = irlap.parse_frame(irlap.i_frame(0x2A, False, ns=7, nr=6, pf=False, info=b"xy").encode())
    assert (f.conn, f.command, f.kind, f.ns, f.nr, f.pf, f.info) == (0x2A, False, "I", 7, 6, False, b"xy")
    s = irlap.parse_frame(irlap.s_frame(3, True, SType.RNR, 4, True).encode())
    assert (s.kind, s.stype, s.nr, s.pf) == ("S", SType.RNR, 4, True)
    u = irlap.parse_frame(irlap.u_frame(3, True, UType.DISC, True).encode())
    assert (u.kind, u.utype) == ("U", UType.DISC)


def test_short_frame_is_an_error_that_says_why():
    with pytest.raises(FrameError, match="1 bytes"):
        irlap.parse_frame(b"\x01")


# negotiation ----------------------------------------------------------------------------------------------------

def test_qos_round_trips_through_its_parameter_list():
    q = Qos.station(bauds=(9600, 57600), max_turnaround_ms=100, data_size=256, window=3, xbofs=5,
                    min_turnaround_us=500, link_disconnect_s=12)
    assert Qos.decode(q.encode()) == q


def test_negotiation_uses_common_type0_and_peer_type1_values():
    pri = Qos.station(link_disconnect_s=8, data_size=2048, window=7)
    sec = Qos.station(bauds=(9600, 19200, 57600), data_size=64, window=2, max_turnaround_ms=100,
                      min_turnaround_us=5000, link_disconnect_s=40)
    p = irlap.negotiate(pri, sec)
    s = irlap.negotiate(sec, pri)
    assert p.baud == s.baud == 57600
    assert p.link_disconnect_us == s.link_disconnect_us == 8_000_000
    assert (p.tx_data_size, p.tx_window, p.peer_max_turnaround_us, p.peer_min_turnaround_us) == (64, 2, 100_000, 5000)
    assert (s.tx_data_size, s.tx_window) == (2048, 7)


def test_no_common_baud_is_refused():
    with pytest.raises(FrameError, match="no common baud"):
        irlap.negotiate(Qos.station(bauds=(9600,)), Qos.station(bauds=(115200,)))


def test_truncated_parameter_list_names_the_byte():
    with pytest.raises(FrameError, match="byte 0"):
        Qos.decode(bytes([irlap.PI_BAUD, 2, 0x02]))


def test_unknown_parameters_are_skipped():
    q = Qos.station()
    assert Qos.decode(bytes([0x42, 1, 0x99]) + q.encode()) == q


# discovery and set-up ---------------------------------------------------------------------------------------------

def test_discovery_and_connection_follow_xid_snrm_ua():
    pri, sec = stations()
    air = Air(pri, sec)
    air.run(0, 100_000)
    kinds = [(d, f.utype) for _, d, f in air.log if f.kind == "U"]
    assert kinds[:4] == [("p>s", UType.XID_CMD), ("s>p", UType.XID_RSP), ("p>s", UType.XID_CMD),
                         ("p>s", UType.SNRM)]
    assert ("s>p", UType.UA) in kinds
    assert pri.peer == SECONDARY_ADDR and sec.peer == PRIMARY_ADDR
    assert pri.peer_nickname == "chip" and sec.peer_nickname == "phone"
    assert pri.state in (PrimaryState.XMIT, PrimaryState.RECV) and sec.state is SecondaryState.NRM
    assert pri.params.baud == sec.params.baud == 115200
    assert pri.conn == sec.conn != irlap.BROADCAST_CONN
    assert [e.kind for e in pri.pop_events()] == ["up"] and [e.kind for e in sec.pop_events()] == ["up"]


def test_unanswered_discovery_retries_after_the_interval():
    pri, _ = stations()
    sent_at = [t for t in range(0, 2_000_000, 10_000) if pri.tick(t)]
    timing = pri.timing
    gap = timing.query_timeout_us + timing.discovery_interval_us
    assert sent_at == [0, gap, 2 * gap]
    assert pri.counters.discovery_timeouts == 3 and not pri.connected


def test_lost_ua_is_repeated_and_connection_completes():
    pri, sec = stations()
    lost = []

    def drop(direction, frame, t):
        if direction == "s>p" and frame.kind == "U" and frame.utype == UType.UA and not lost:
            lost.append(t)
            return True
        return False

    air = Air(pri, sec, drop)
    air.run(0, 1_500_000)
    assert lost and pri.connected and sec.connected
    assert pri.counters.setup_timeouts == 1 and sec.counters.connects == 1


def test_secondary_refuses_snrm_without_common_baud():
    pri = Primary(PRIMARY_ADDR, "phone", Qos.station(bauds=(9600,)))
    sec = Secondary(SECONDARY_ADDR, "chip", Qos.station(bauds=(115200,), data_size=64))
    Air(pri, sec).run(0, 300_000)
    assert not pri.connected and not sec.connected
    assert sec.counters.negotiation_failures >= 1


# data transfer ------------------------------------------------------------------------------------------------------

def test_data_crosses_both_ways_in_64_byte_frames_within_the_window():
    pri, sec, air = connected(sec_window=7)
    data_down, data_up = bytes(range(256)) * 8, bytes(reversed(range(256))) * 4
    pri.send(data_down)
    sec.send(data_up)
    air.log.clear()
    air.run(100_000, 600_000)
    assert sec.recv() == data_down and pri.recv() == data_up
    bursts, run = [], 0
    for _, d, f in air.log:
        if d == "p>s" and f.kind == "I":
            assert len(f.info) <= 64
            run += 1
            if f.pf:
                bursts.append(run)
                run = 0
    assert max(bursts) == 7  # the window is used fully but never exceeded
    assert {f.ns for _, d, f in air.log if d == "p>s" and f.kind == "I"} == set(range(8))  # Ns wraps modulo 8
    assert pri.counters.retransmissions == 0 and pri.counters.bytes_sent == len(data_down)


def test_rej_triggers_go_back_n_from_nr():
    pri, sec, air = connected(sec_window=7)
    dropped = []

    def drop(direction, frame, t):
        if direction == "p>s" and frame.kind == "I" and frame.ns == 2 and not dropped:
            dropped.append(frame)
            return True
        return False

    air.drop = drop
    air.log.clear()
    pri.send(bytes(64 * 7))
    air.run(100_000, 300_000)
    assert dropped and sec.recv() == bytes(64 * 7)
    rej = [f for _, d, f in air.log if d == "s>p" and f.kind == "S" and f.stype == SType.REJ]
    assert rej and rej[0].nr == 2 and rej[0].pf
    resent = [f.ns for _, d, f in air.log if d == "p>s" and f.kind == "I"][7:]
    assert resent == [2, 3, 4, 5, 6]
    assert pri.counters.retransmissions == 5 and pri.counters.rej_received == 1
    assert sec.counters.rej_sent == 1 and sec.counters.rx_sequence_errors == 4


def test_lost_final_frame_fires_f_timer_and_data_arrives_once():
    pri, sec, air = connected(sec_window=1)
    dropped = []

    def drop(direction, frame, t):
        if direction == "s>p" and frame.kind == "I" and len(dropped) < 2:
            dropped.append(t)
            return True
        return False

    air.drop = drop
    sec.send(b"event-1")
    air.run(100_000, 2_000_000)
    assert pri.recv() == b"event-1"
    assert pri.counters.f_timer_expiries == 2 and sec.counters.retransmissions == 2
    assert pri.connected and sec.connected


def test_random_loss_both_ways_delivers_exactly_once_in_order():
    pri, sec, air = connected(sec_window=7)
    rng = np.random.default_rng(42)
    air.drop = lambda direction, frame, t: rng.random() < 0.2
    down = np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes()
    up = np.random.default_rng(2).integers(0, 256, 3000, dtype=np.uint8).tobytes()
    got_down, got_up = bytearray(), bytearray()
    for i in range(0, len(down), 500):
        pri.send(down[i : i + 500])
    sec.send(up)
    t = 100_000
    while (len(got_down) < len(down) or len(got_up) < len(up)) and t < 60_000_000:
        air.run(t, t + 100_000)
        t += 100_000
        got_down += sec.recv()
        got_up += pri.recv()
    assert bytes(got_down) == down and bytes(got_up) == up
    assert pri.counters.retransmissions > 0 and sec.counters.retransmissions > 0
    assert pri.counters.f_timer_expiries > 0 and pri.counters.link_lost == 0


def test_busy_receiver_answers_rnr_and_the_sender_holds_back():
    pri, sec, air = connected(sec_window=7)
    sec.rx_limit = 64
    pri.send(bytes(64 * 4))
    air.log.clear()
    air.run(100_000, 200_000)
    assert pri.counters.rnr_received > 0 and sec.counters.rnr_sent > 0
    assert len(sec.received) == 64
    held = [f for _, d, f in air.log[-20:] if d == "p>s" and f.kind == "I"]
    assert held == []  # no I-frames while the peer says RNR
    got = sec.recv()
    for _ in range(10):
        air.run(200_000 + _ * 20_000, 220_000 + _ * 20_000)
        got += sec.recv()
    assert got == bytes(64 * 4)


def test_secondary_answers_after_its_turnaround():
    pri, sec, air = connected(turnaround_us=7000)
    air.log.clear()
    pri.send(b"x")
    air.run(100_000, 150_000)
    polls = [t for t, d, f in air.log if d == "p>s" and f.pf]
    finals = [t for t, d, f in air.log if d == "s>p" and f.pf]
    assert finals[0] - polls[0] == 7000  # the poll reaches the secondary in the same step; it answers 7 ms later


# link loss and teardown -------------------------------------------------------------------------------------------

def test_silence_longer_than_link_disconnect_time_drops_both_ends_then_reconnects():
    pri, sec, air = connected(ldt_s=3)
    pri.pop_events(), sec.pop_events()
    air.drop = lambda direction, frame, t: 1_000_000 <= t < 6_000_000
    air.run(100_000, 1_100_000)
    pri.send(b"lost in the dark")
    air.run(1_100_000, 5_900_000)
    assert not pri.connected and not sec.connected
    (p_down,) = pri.pop_events()
    (s_down,) = sec.pop_events()
    assert p_down.kind == s_down.kind == "down" and "link-disconnect" in p_down.reason
    # both ends last heard each other just before the cut at 1 s, and give up 3 s (the negotiated time) later
    assert 3_980_000 <= p_down.t_us <= 4_010_000  # idle polls are 10 ms apart
    assert 3_990_000 <= s_down.t_us <= 4_010_000
    assert pri.counters.link_lost == 1 and sec.counters.link_lost == 1
    assert pri.counters.bytes_discarded > 0
    air.run(5_900_000, 8_000_000)
    assert pri.connected and sec.connected
    assert [e.kind for e in pri.pop_events()] == ["up"] and [e.kind for e in sec.pop_events()] == ["up"]
    pri.send(b"back")
    air.run(8_000_000, 8_200_000)
    assert sec.recv() == b"back"


def test_disc_closes_both_ends_and_primary_stays_closed_until_connect():
    pri, sec, air = connected()
    pri.pop_events(), sec.pop_events()
    pri.disconnect()
    air.run(100_000, 1_500_000)
    assert not pri.connected and not sec.connected and pri.state is PrimaryState.NDM
    assert [e.reason for e in pri.pop_events()] == ["closed by primary"]
    assert [e.reason for e in sec.pop_events()] == ["disconnected by primary"]
    assert pri.counters.discoveries == 1  # no rediscovery while closed
    pri.connect()
    air.run(1_500_000, 1_700_000)
    assert pri.connected and sec.connected


def test_secondary_drops_stale_connection_when_primary_rediscovers():
    pri, sec, air = connected()
    fresh = Primary(0x0BADF00D, "other phone", Qos.station())
    air2 = Air(fresh, sec)
    air2.run(200_000, 400_000)
    assert sec.connected and sec.peer == 0x0BADF00D and fresh.connected
    assert [e.kind for e in sec.pop_events()] == ["up", "down", "up"]


# robustness -------------------------------------------------------------------------------------------------------

@settings(max_examples=150, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=12), st.integers(0, 2))
def test_garbage_frames_never_raise_in_any_state(frames, phase):
    pri, sec, air = connected() if phase else (*stations(), None)
    for i, raw in enumerate(frames):
        pri.feed(raw, 200_000 + i)
        sec.feed(raw, 200_000 + i)
        pri.tick(200_000 + i)
        sec.tick(200_000 + i)
    if phase == 2:  # and the link still works afterwards (or recovers)
        air = Air(pri, sec)
        air.run(300_000, 5_000_000, 5000)
        pri.send(b"ok")
        air.run(5_000_000, 6_000_000)
        assert sec.recv().endswith(b"ok") or not pri.connected


def test_bad_device_address_is_refused():
    with pytest.raises(ValueError, match="device address"):
        Primary(0, "x")
    with pytest.raises(ValueError, match="device address"):
        Secondary(irlap.BROADCAST_DEVICE, "x")


def test_reset_secondary_answers_dm_and_primary_reconnects_without_waiting_out_the_link_timer():
    pri, sec, air = connected()
    pri.pop_events(), sec.pop_events()
    sec.reset()
    air.log.clear()
    air.run(100_000, 700_000)
    dm = [(t, f) for t, d, f in air.log if d == "s>p" and f.kind == "U" and f.utype == UType.DM]
    assert dm and dm[0][1].conn == 0x01  # addressed to the dropped connection
    assert [e.reason for e in sec.pop_events()][:1] == ["secondary reset"]
    (down, up) = pri.pop_events()
    assert down.reason == "secondary sent DM" and down.t_us < 500_000  # one F-timer, not the 3 s link timer
    assert up.kind == "up" and pri.connected and sec.connected
