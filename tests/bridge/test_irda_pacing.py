"""Baud-rate pacing in virtual time."""

from __future__ import annotations

import pytest

from bridge.irda.pacing import Pacer


def test_bytes_leave_at_the_baud_rate():
    pacer = Pacer(9600)  # 1041.7 us per byte
    pacer.push(bytes(10), now_us=0)
    assert pacer.release(1000) == b""
    assert len(pacer.release(1042)) == 1
    assert len(pacer.release(5000)) == 3
    assert len(pacer.release(10_417)) == 6 and pacer.queued == 0


def test_line_stays_busy_between_writes():
    pacer = Pacer(115200)
    pacer.push(bytes(100), 0)
    pacer.push(bytes(100), 10)
    assert pacer.busy_until_us() == 17_362  # 200 bytes * 86.8 us, rounded up per write
    assert len(pacer.release(8_681)) == 100
    assert len(pacer.release(17_362)) == 200 - 100


def test_idle_line_starts_at_the_write_time():
    pacer = Pacer(9600)
    pacer.push(b"a", 0)
    assert pacer.release(2000) == b"a"
    pacer.push(b"b", 50_000)
    assert pacer.release(50_500) == b"" and pacer.release(51_042) == b"b"


def test_baud_change_applies_to_later_writes():
    pacer = Pacer(9600)
    pacer.push(b"slow", 0)
    pacer.set_baud(115200)
    pacer.push(b"fast", 0)
    assert pacer.release(4167) == b"slow"
    assert pacer.release(4167 + 348) == b"slowfast"[4:]


def test_bad_baud_is_refused():
    with pytest.raises(ValueError, match="baud"):
        Pacer().set_baud(0)


def test_pacer_clear_drops_unsent_bytes():
    pacer = Pacer(9600)
    pacer.push(bytes(10), 0)
    assert pacer.clear() == 10 and pacer.release(10**9) == b""
