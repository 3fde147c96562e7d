"""The short CI version of `python -m benchmarks.fuzz`: every parser and engine, a few hundred seeded mutated
inputs each; any exception other than maslam's own error is a crash, any input slower than 1 s a hang."""

from __future__ import annotations

import pytest

from benchmarks.fuzz import TARGETS, fuzz


@pytest.mark.parametrize("name", list(TARGETS))
def test_no_input_crashes_or_hangs_a_parser(name):
    row = fuzz(name, 300 if name not in ("arena_png", "mtn", "motion512") else 100, seed=18, hang_s=1.0)
    assert row.crashes == 0, row.first_crash
    assert row.hangs == 0, f"slowest input {row.slowest_s:.2f} s"
    assert row.inputs > 0
