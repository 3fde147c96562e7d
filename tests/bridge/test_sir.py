"""SIR framing: the reference examples, the receiver's error paths and round-trip properties."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import crc
from bridge.irda import sir


def test_fcs_check_value():
    assert sir.fcs(b"123456789") == 0x906E


def test_residue_over_payload_and_fcs_low_byte_first():
    data = b"123456789"
    check = sir.fcs(data)
    assert crc.update(crc.INIT, data + bytes([check & 0xFF, check >> 8])) == 0xF0B8


def test_wrap_reference_example():
    frame = sir.wrap(bytes([0xC0, 0x7D, 0x01]), xbofs=2)
    assert frame == bytes.fromhex("FF FF C0 7D E0 7D 5D 01 63 9D C1")


def test_wrap_rejects_bad_xbofs():
    import pytest

    with pytest.raises(ValueError, match="xbofs"):
        sir.wrap(b"x", xbofs=-1)
    with pytest.raises(ValueError, match="xbofs"):
        sir.wrap(b"x", xbofs=sir.MAX_XBOFS + 1)


def test_only_three_bytes_are_escaped():
    payload = bytes(range(256))
    body = sir.wrap(payload)[1:-1]
    assert sir.BOF not in body and sir.EOF not in body
    # every CE in the body introduces one escaped special byte
    escaped = [body[i + 1] ^ sir.TRANS for i, b in enumerate(body) if b == sir.CE]
    assert set(escaped) <= {sir.BOF, sir.EOF, sir.CE}


def test_receiver_decodes_reference_example():
    rx = sir.SirReceiver()
    assert rx.feed(bytes.fromhex("FF FF C0 7D E0 7D 5D 01 63 9D C1")) == [bytes([0xC0, 0x7D, 0x01])]
    assert rx.counters.rx_frames == 1 and rx.counters.rx_bytes == 3


def test_repeated_bofs_are_fine():
    rx = sir.SirReceiver()
    frame = sir.wrap(b"abc")
    assert rx.feed(bytes([sir.BOF] * 5) + frame[1:]) == [b"abc"]


def test_bad_fcs_is_dropped_and_counted():
    rx = sir.SirReceiver()
    frame = bytearray(sir.wrap(b"hello"))
    frame[2] ^= 0x01
    assert rx.feed(bytes(frame)) == []
    assert rx.counters.rx_crc_errors == 1
    assert rx.feed(sir.wrap(b"next")) == [b"next"]


def test_bof_inside_frame_abandons_it():
    rx = sir.SirReceiver()
    broken = sir.wrap(b"first")[:-3]  # cut before the end
    assert rx.feed(broken + sir.wrap(b"second")) == [b"second"]
    assert rx.counters.rx_aborted == 1


def test_eof_outside_frame_is_counted_missed():
    rx = sir.SirReceiver()
    assert rx.feed(bytes([sir.EOF]) + sir.wrap(b"ok")) == [b"ok"]
    assert rx.counters.rx_missed == 1


def test_ce_eof_aborts():
    rx = sir.SirReceiver()
    assert rx.feed(bytes([sir.BOF, 0x41, sir.CE, sir.EOF])) == []
    assert rx.counters.rx_aborted == 1 and rx.state is sir.RxState.OUTSIDE_FRAME


def test_ce_ce_is_an_escape_error():
    rx = sir.SirReceiver()
    assert rx.feed(bytes([sir.BOF, 0x41, sir.CE, sir.CE, 0x41, sir.EOF])) == []
    assert rx.counters.rx_escape_errors == 1


def test_runt_frames_are_counted():
    rx = sir.SirReceiver()
    assert rx.feed(bytes([sir.BOF, sir.EOF, sir.BOF, 0x01, sir.EOF])) == []
    assert rx.counters.rx_runts == 2


def test_overflow_drops_long_frame_and_recovers():
    rx = sir.SirReceiver(max_frame=8)
    assert rx.feed(sir.wrap(bytes(9)) + sir.wrap(bytes(8))) == [bytes(8)]
    assert rx.counters.rx_overflow == 1


def test_noise_outside_frame_sets_media_busy():
    rx = sir.SirReceiver()
    rx.feed(bytes([sir.XBOF] * 4))
    assert not rx.media_busy and rx.counters.rx_noise_bytes == 0
    rx.feed(b"\x12")
    assert rx.media_busy and rx.counters.rx_noise_bytes == 1


escape_heavy = st.lists(st.sampled_from([sir.BOF, sir.EOF, sir.CE, sir.XBOF, sir.TRANS, 0x5D, 0xE0, 0x00]),
                        max_size=80).map(bytes)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=120), escape_heavy), max_size=6), st.integers(0, 12),
       st.integers(1, 17))
def test_round_trip_in_any_chunking(payloads, xbofs, chunk):
    wire = b"".join(sir.wrap(p, xbofs) for p in payloads)
    rx = sir.SirReceiver()
    out = []
    for i in range(0, len(wire), chunk):
        out += rx.feed(wire[i : i + chunk])
    assert out == payloads
    assert rx.counters.rx_crc_errors == 0 and rx.counters.rx_aborted == 0


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=1, max_size=60), st.integers(0, 10_000), st.integers(0, 7))
def test_single_bit_flip_never_delivers_a_wrong_frame(payload, where, bit):
    wire = bytearray(sir.wrap(payload))
    wire[where % len(wire)] ^= 1 << bit
    rx = sir.SirReceiver()
    out = rx.feed(bytes(wire)) + rx.feed(sir.wrap(b"after"))
    # CRC-16 detects every single-bit error; framing bytes hit by the flip may split or merge frames
    assert all(frame in (payload, b"after") for frame in out)
    assert out[-1] == b"after"


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=400))
def test_arbitrary_bytes_never_raise(noise):
    rx = sir.SirReceiver(max_frame=64)
    frames = rx.feed(noise)
    assert all(len(f) <= 64 for f in frames)
