"""The phone <-> controller message codec: framing, resynchronisation, and every typed payload."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import phonelink as pl
from bridge.phonelink import Message, MessageParser, MsgType


def test_encode_layout_is_sync_header_payload_fcs():
    raw = pl.play(7, page=300, count=2).encode()
    assert raw[:2] == b"\xa5\x5a"
    assert raw[2:7] == bytes([pl.VERSION, MsgType.PLAY, 7, 3, 0])
    assert raw[7:10] == bytes([0x2C, 0x01, 2])
    from bridge import crc

    assert int.from_bytes(raw[10:], "little") == crc.x25(raw[2:10])


def test_parser_resynchronises_after_garbage_and_counts_it():
    parser = MessageParser()
    good = pl.stop(3)
    assert parser.feed(b"\x00\xa5\x11junk" + good.encode()) == [good]
    assert parser.counters.garbage_bytes == 7 and parser.counters.messages == 1


def test_parser_drops_bad_crc_and_keeps_the_next_message():
    parser = MessageParser()
    bad = bytearray(pl.status(1).encode())
    bad[-1] ^= 0xFF
    nxt = pl.hello(2)
    assert parser.feed(bytes(bad) + nxt.encode()) == [nxt]
    assert parser.counters.crc_errors == 1


def test_parser_rejects_oversized_length_field():
    parser = MessageParser()
    header = pl.SYNC + pl.HEADER.pack(pl.VERSION, MsgType.DXL, 0, pl.MAX_PAYLOAD + 1)
    assert parser.feed(header + pl.hello(5).encode()) == [pl.hello(5)]
    assert parser.counters.length_errors == 1


def test_encode_refuses_oversized_payload():
    with pytest.raises(ValueError, match="exceeds"):
        Message(MsgType.FLASH_WRITE, 0, bytes(pl.MAX_PAYLOAD + 1)).encode()


def test_other_versions_are_parsed_so_the_controller_can_reply_bad_version():
    msg = Message(MsgType.HELLO, 1, b"", version=2)
    (got,) = MessageParser().feed(msg.encode())
    assert got.version == 2


@pytest.mark.parametrize(
    "msg, mtype, payload",
    [
        (pl.hello(1), MsgType.HELLO, b""),
        (pl.stop(1), MsgType.STOP, b""),
        (pl.halt(1), MsgType.HALT, b""),
        (pl.status(1), MsgType.STATUS, b""),
        (pl.recover(1), MsgType.RECOVER, b""),
        (pl.reboot(1), MsgType.REBOOT, b""),
        (pl.flash_erase(1), MsgType.FLASH_ERASE, b""),
        (pl.flash_verify(1), MsgType.FLASH_VERIFY, b""),
        (pl.flash_commit(1), MsgType.FLASH_COMMIT, b""),
        (pl.flash_commit(1, 0x11223344), MsgType.FLASH_COMMIT, bytes.fromhex("44332211")),
        (pl.flash_write(1, 0x100, b"ab"), MsgType.FLASH_WRITE, bytes.fromhex("00010000") + b"ab"),
        (pl.flash_read(1, 0x10, 512), MsgType.FLASH_READ, bytes.fromhex("10000000 0002")),
        (pl.dxl(1, b"\xff\xff\x01\x02\x01\xfb"), MsgType.DXL, b"\xff\xff\x01\x02\x01\xfb"),
    ],
)
def test_request_helpers_have_documented_layouts(msg, mtype, payload):
    assert msg.type == mtype and msg.payload == payload
    assert MessageParser().feed(msg.encode()) == [msg]


def test_flash_write_size_limits():
    with pytest.raises(ValueError, match="data bytes"):
        pl.flash_write(0, 0, b"")
    with pytest.raises(ValueError, match="data bytes"):
        pl.flash_write(0, 0, bytes(pl.FLASH_WRITE_MAX + 1))
    assert len(pl.flash_write(0, 0, bytes(pl.FLASH_WRITE_MAX)).payload) == pl.MAX_PAYLOAD


def test_identity_round_trip():
    ident = pl.Identity((1, 0), 256, 65536, 2, 18, "maslam-cm5-emu")
    assert pl.decode_identity(pl.identity(4, ident)) == ident


def test_status_round_trip():
    st_ = pl.Status(True, False, True, 33, 0, 0, 0, 96, 41)
    msg = pl.status_reply(2, st_)
    assert len(msg.payload) == pl.STATUS_LAYOUT.size == 9
    assert pl.decode_status(msg) == st_


def test_error_ack_events_and_flash_replies_decode():
    err = pl.decode_error(pl.error(9, MsgType.PLAY, pl.ErrorCode.BUSY, "page 3 is playing"))
    assert (err.of_type, err.code_name(), err.detail) == (MsgType.PLAY, "BUSY", "page 3 is playing")
    assert pl.decode_ack(pl.ack(1, MsgType.STOP)) == MsgType.STOP
    assert pl.decode_play(pl.play(1, 12, 4)) == (12, 4)
    assert pl.decode_motion_done(pl.motion_done(1, 12, pl.MotionResult.STOPPED, 4)) == pl.MotionDone(12, 1, 4)
    assert pl.decode_alarm(pl.alarm(1, 13, 0x20, 900)) == pl.Alarm(13, 0x20, 900)
    assert pl.decode_verify(pl.verify_reply(1, 1000, 0xDEADBEEF)) == (1000, 0xDEADBEEF)
    assert pl.decode_flash_data(pl.flash_data(1, 64, b"xyz")) == (64, b"xyz")
    assert pl.decode_flash_write(pl.flash_write(1, 8, b"q")) == (8, b"q")
    assert pl.decode_flash_read(pl.flash_read(1, 8, 16)) == (8, 16)


@pytest.mark.parametrize(
    "decoder, msg",
    [
        (pl.decode_status, Message(MsgType.STATUS_REPLY, 3, b"\x00" * 8)),
        (pl.decode_identity, Message(MsgType.IDENTITY, 3, b"\x01")),
        (pl.decode_error, Message(MsgType.ERROR, 3, b"\x02")),
        (pl.decode_ack, Message(MsgType.ACK, 3, b"")),
        (pl.decode_play, Message(MsgType.PLAY, 3, b"\x01\x00\x00\x00")),
        (pl.decode_motion_done, Message(MsgType.MOTION_DONE, 3, b"")),
        (pl.decode_alarm, Message(MsgType.ALARM, 3, b"\x01")),
        (pl.decode_verify, Message(MsgType.VERIFY_REPLY, 3, b"\x01")),
        (pl.decode_flash_write, Message(MsgType.FLASH_WRITE, 3, b"\x00\x00\x00\x00")),
        (pl.decode_flash_read, Message(MsgType.FLASH_READ, 3, b"\x00")),
        (pl.decode_flash_data, Message(MsgType.FLASH_DATA, 3, b"\x00")),
    ],
)
def test_decoders_name_the_message_and_the_size(decoder, msg):
    with pytest.raises(pl.PayloadError, match=r"\(seq 3\) payload is \d+ bytes"):
        decoder(msg)


messages = st.builds(Message, st.sampled_from(list(MsgType)), st.integers(0, 255), st.binary(max_size=300))


@settings(max_examples=100, deadline=None)
@given(st.lists(messages, max_size=8), st.integers(1, 50), st.binary(max_size=20))
def test_any_messages_survive_any_chunking_and_leading_garbage(msgs, chunk, garbage):
    garbage = garbage.replace(pl.SYNC[:1], b"")
    wire = garbage + b"".join(m.encode() for m in msgs)
    parser = MessageParser()
    out = []
    for i in range(0, len(wire), chunk):
        out += parser.feed(wire[i : i + chunk])
    assert out == msgs


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=600))
def test_arbitrary_bytes_never_raise(noise):
    parser = MessageParser()
    for msg in parser.feed(noise):
        assert len(msg.payload) <= pl.MAX_PAYLOAD
