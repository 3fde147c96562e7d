"""Byte formats of the emulated radio: envelope, L2CAP basic frame, signalling; malformed input is a clear error."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bridge.l2cap import frames as f
from bridge.l2cap import validate_psm
from bridge.l2cap.link_model import LinkModel

u16 = st.integers(0, 0xFFFF)
ident = st.integers(1, 255)
addr = st.binary(min_size=6, max_size=6).map(f.format_bdaddr)

commands = st.one_of(
    st.builds(f.ConnectionReq, ident, u16, u16),
    st.builds(f.ConnectionRsp, ident, u16, u16, u16, u16),
    st.builds(f.ConfigureReq, ident, u16, st.none() | u16, u16),
    st.builds(f.ConfigureRsp, ident, u16, u16, st.none() | u16, u16),
    st.builds(f.DisconnectionReq, ident, u16, u16),
    st.builds(f.DisconnectionRsp, ident, u16, u16),
    st.builds(f.CommandReject, ident, u16),
)


@given(st.lists(commands, min_size=1, max_size=4))
def test_signalling_round_trip(cmds):
    payload = b"".join(f.encode_command(c) for c in cmds)
    assert f.decode_commands(payload) == cmds


@given(st.integers(1, 0xFFFF), st.binary(max_size=2000))
def test_basic_frame_round_trip(cid, payload):
    assert f.parse_basic_frame(f.basic_frame(cid, payload)) == (cid, payload)


@given(st.sampled_from([f.KIND_RADIO, f.KIND_DETACH]), addr, addr, st.integers(0, 2**32 - 1),
       st.integers(0, 2**32 - 1), st.binary(max_size=100))
def test_envelope_round_trip(kind, src, dst, seq, delay, body):
    env = f.Envelope(kind, src, dst, seq, delay, body)
    assert f.Envelope.decode(env.encode()) == env


@given(st.binary(max_size=40))
def test_garbage_never_crashes_decoders(junk):
    for decode in (f.Envelope.decode, f.parse_basic_frame, f.decode_commands):
        try:
            decode(junk)
        except f.FrameError as exc:
            assert str(exc)


def test_basic_frame_is_little_endian_length_then_cid():
    assert f.basic_frame(0x0040, b"hi") == b"\x02\x00\x40\x00hi"
    # Connection request (code 2, ident 7, length 4): PSM 0x1001, source CID 0x0040
    assert f.encode_command(f.ConnectionReq(7, 0x1001, 0x0040)) == bytes.fromhex("02070400 0110 4000")
    # Configure request carrying the MTU option (type 1, length 2, 672)
    assert f.encode_command(f.ConfigureReq(1, 0x0041, 672)) == bytes.fromhex("04010800 4100 0000 0102a002")


@pytest.mark.parametrize(
    "data, where",
    [
        (b"\x05\x00\x40\x00hi", "length field 5"),
        (b"\x00\x00\x00\x00", "null identifier"),
        (b"\x01", "basic header"),
    ],
)
def test_bad_basic_frames_say_what(data, where):
    with pytest.raises(f.FrameError, match=where):
        f.parse_basic_frame(data)


@pytest.mark.parametrize(
    "payload, where",
    [
        (bytes.fromhex("0201040001"), "length 4 but only 1"),
        (bytes.fromhex("02000400 0110 4000"), "identifier 0x00"),
        (bytes.fromhex("7f010000"), "unknown command code"),
        (bytes.fromhex("02010200 0110"), "needs 4"),
        (bytes.fromhex("04010900 4100 0000 0103a00200"), "MTU option length 3"),
        (bytes.fromhex("04010700 4100 0000 0103a0"), "runs past the command"),
        (bytes.fromhex("04010500 4100 0000 01"), "truncated option"),
        (bytes.fromhex("0201"), "truncated command header"),
    ],
)
def test_bad_signalling_says_what(payload, where):
    with pytest.raises(f.FrameError, match=where):
        f.decode_commands(payload)


def test_unknown_hint_options_skipped():
    payload = bytes.fromhex("04010c00 4100 0000 8202ffff 0102a002")  # hint option 0x82 then MTU
    (cmd,) = f.decode_commands(payload)
    assert cmd.mtu == 672


@pytest.mark.parametrize("text", ["00:11:22:33:44", "zz:11:22:33:44:55", "", "00:11:22:33:44:55:66"])
def test_bad_addresses(text):
    with pytest.raises(ValueError, match="Bluetooth address"):
        f.parse_bdaddr(text)


def test_addresses_normalise():
    assert f.normalize_bdaddr("0011223344aa") == "00:11:22:33:44:AA"


@pytest.mark.parametrize("psm", [0x1001, 0x1003, 0x10FF, 0x1201, 0xFEFF])
def test_valid_psms(psm):
    assert validate_psm(psm) == psm


def test_packet_choice_and_air_time():
    basic, edr = LinkModel(rate="basic"), LinkModel(rate="edr")
    assert basic.packets_for(20) == [(20, 1)]
    assert basic.packets_for(672) == [(339, 5), (333, 5)]
    assert edr.packets_for(672) == [(672, 5)]
    assert basic.air_time_us(672, 0.0, None) == 2 * 6 * 625
    assert basic.nominal_rate_bps() == pytest.approx(723_200)


def test_link_model_validation():
    with pytest.raises(ValueError, match="rate"):
        LinkModel(rate="le")
    with pytest.raises(ValueError, match="loss"):
        LinkModel(edge_loss=1.0)
    with pytest.raises(ValueError, match="loss_start_m"):
        LinkModel(loss_start_m=12.0)
