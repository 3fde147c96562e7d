"""Protocol 1.0 codec and streaming parser."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bridge import dynamixel as dx


def test_manual_packets_encode_byte_exact() -> None:
    assert dx.instruction(1, dx.PING) == bytes.fromhex("FF FF 01 02 01 FB")
    assert dx.read(1, 0x2B, 1) == bytes.fromhex("FF FF 01 04 02 2B 01 CC")
    assert dx.write(0xFE, 3, b"\x01") == bytes.fromhex("FF FF FE 04 03 03 01 F6")
    assert dx.instruction(1, dx.REG_WRITE, bytes((0x1E,)) + dx.u16(500)) == bytes.fromhex("FF FF 01 05 04 1E F4 01 E2")
    assert dx.instruction(0xFE, dx.ACTION) == bytes.fromhex("FF FF FE 02 05 FA")
    assert dx.instruction(0, dx.FACTORY_RESET) == bytes.fromhex("FF FF 00 02 06 F7")
    sync = dx.sync_write(0x1E, 4, {0: bytes.fromhex("10 00 50 01"), 1: bytes.fromhex("20 02 60 03")})
    assert sync == bytes.fromhex("FF FF FE 0E 83 1E 04 00 10 00 50 01 01 20 02 60 03 67")
    assert dx.status(1, 0x24) == bytes.fromhex("FF FF 01 02 24 D8")
    assert dx.status(1, 0, b"\x20") == bytes.fromhex("FF FF 01 03 00 20 DB")


def test_builders_reject_bad_fields_with_reason() -> None:
    with pytest.raises(dx.DynamixelError, match="id 255"):
        dx.instruction(255, dx.PING)
    with pytest.raises(dx.DynamixelError, match="expected 2"):
        dx.sync_write(30, 2, {1: b"\x00"})
    with pytest.raises(dx.DynamixelError, match="253"):
        dx.instruction(1, dx.WRITE, bytes(254))


def test_parser_resyncs_after_garbage_and_counts_it() -> None:
    p = dx.PacketParser()
    good = dx.instruction(3, dx.PING)
    out = p.feed(b"\x00\x12\xff\x55" + good + b"\xff\xff\xff" + good)
    assert [(q.id, q.code) for q in out] == [(3, dx.PING), (3, dx.PING)]
    assert p.counters.garbage_bytes == 7  # 4 junk bytes + 3 surplus FF before the header
    assert p.counters.packets == 2


def test_parser_bad_checksum_consumed_whole_and_optionally_kept() -> None:
    bad = bytearray(dx.read(1, 36, 2))
    bad[-1] ^= 0x55
    good = dx.instruction(2, dx.PING)
    p = dx.PacketParser()
    assert [q.id for q in p.feed(bytes(bad) + good)] == [2]
    assert p.counters.checksum_errors == 1
    keep = dx.PacketParser(keep_bad=True)
    got = keep.feed(bytes(bad))
    assert len(got) == 1 and not got[0].checksum_ok and got[0].params == bytes((36, 2))


def test_parser_rejects_oversized_and_short_length_then_finds_next_packet() -> None:
    p = dx.PacketParser(max_params=10)
    good = dx.instruction(5, dx.PING)
    out = p.feed(b"\xff\xff\x01\xf0\x03" + b"\xff\xff\x01\x01" + good)
    assert [q.id for q in out] == [5]
    assert p.counters.oversized == 1
    assert p.counters.bad_length == 1


def test_parser_drops_packet_after_intra_packet_gap() -> None:
    p = dx.PacketParser()
    pkt = dx.read(1, 36, 2)
    assert p.feed(pkt[:4], now_us=0) == []
    assert p.feed(pkt[4:], now_us=100_001) == []  # the rest arrives too late: the partial is dropped
    assert p.counters.gap_timeouts == 1
    assert p.feed(pkt[:4], now_us=200_000) == []
    assert [q.id for q in p.feed(pkt[4:], now_us=299_000)] == [1]


@given(st.integers(0, 253), st.integers(0, 255), st.binary(max_size=60), st.binary(max_size=40))
def test_round_trip_through_any_split(dev: int, code: int, params: bytes, junk: bytes) -> None:
    pkt = dx.instruction(dev, code, params)
    stream = junk.replace(b"\xff", b"") + pkt
    p = dx.PacketParser()
    got = []
    for i in range(0, len(stream), 3):
        got += p.feed(stream[i : i + 3])
    assert got == [dx.Packet(dev, code, params)]
    assert got[0].encode() == pkt


@given(st.binary(max_size=400))
def test_parser_never_raises_and_bounds_its_buffer(data: bytes) -> None:
    p = dx.PacketParser()
    for q in p.feed(data):
        assert q.encode()[2:-1] and dx.checksum(q.encode()[2:-1]) == q.encode()[-1]
    assert p.pending <= dx.DEFAULT_MAX_PARAMS + 6
