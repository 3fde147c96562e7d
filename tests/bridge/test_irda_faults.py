"""Seeded wire faults: statistics, determinism, cut and restore."""

from __future__ import annotations

import pytest

from bridge.irda.faults import WireFaults
from bridge.stream import memory_pair


def through(faults: WireFaults, data: bytes, chunks: int = 10) -> bytes:
    a, b = memory_pair()
    wire = faults.wrap(a)
    step = max(1, len(data) // chunks)
    for i in range(0, len(data), step):
        wire.write(data[i : i + step])
    return b.read()


def test_clean_wire_passes_bytes_unchanged():
    assert through(WireFaults(seed=1), bytes(range(256)) * 4) == bytes(range(256)) * 4


def test_bit_error_rate_flips_about_the_expected_number_of_bits():
    faults = WireFaults(seed=2, ber=1e-3)
    data = bytes(100_000)
    out = through(faults, data)
    flipped = sum(bin(b).count("1") for b in out)
    assert flipped == faults.counters.bits_flipped
    assert 700 <= flipped <= 900  # 800 expected


def test_bursts_replace_runs_of_bytes():
    faults = WireFaults(seed=3, burst_rate=1e-3, burst_len=(4, 4))
    out = through(faults, bytes(50_000))
    assert 30 <= faults.counters.bursts <= 70
    assert faults.counters.burst_bytes <= 4 * faults.counters.bursts and len(out) == 50_000


def test_dropped_bytes_shorten_the_stream():
    faults = WireFaults(seed=4, drop_rate=0.01)
    out = through(faults, bytes(20_000))
    assert len(out) == 20_000 - faults.counters.bytes_dropped and 120 <= faults.counters.bytes_dropped <= 280


def test_cut_loses_everything_in_both_directions_until_restore():
    faults = WireFaults(seed=5)
    a, b = memory_pair()
    wa, wb = faults.wrap(a), faults.wrap(b)
    faults.cut()
    wa.write(b"ping")
    wb.write(b"pong")
    assert a.read() == b"" and b.read() == b"" and faults.counters.bytes_cut == 8
    faults.restore()
    wa.write(b"ping")
    assert b.read() == b"ping"


def test_same_seed_same_faults_and_streams_are_independent():
    data = bytes(range(256)) * 40
    runs = [through(WireFaults(seed=9, ber=5e-3, burst_rate=1e-3, drop_rate=1e-3), data) for _ in range(2)]
    assert runs[0] == runs[1]
    assert through(WireFaults(seed=10, ber=5e-3), data) != through(WireFaults(seed=9, ber=5e-3), data)


@pytest.mark.parametrize("kw", [{"ber": 1.5}, {"burst_rate": -0.1}, {"drop_rate": 2}, {"burst_len": (0, 3)},
                                {"burst_len": (5, 2)}])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError):
        WireFaults(**kw)
