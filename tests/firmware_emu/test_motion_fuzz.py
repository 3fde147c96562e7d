"""Damaged and random input never crashes a reader: it loads or raises MotionFormatError; profiles stay sane."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_emu.motion.model import MotionFormatError
from firmware_emu.motion.motion512 import PAGE_SIZE, checksum_byte, parse_motion512
from firmware_emu.motion.mtn import parse_mtn
from firmware_emu.motion.playback import trapezoid_offsets
from firmware_emu.motion.project_format import parse_project
from helpers import MTN

DATA = MTN
needs_data = pytest.mark.skipif(DATA is None, reason="shared third-party data not available")
STAIRS = (DATA / "stairs_no_trailer.mtn").read_bytes() if DATA else b""
DARWIN = (DATA / "darwin_motion_4096.bin").read_bytes() if DATA else b""

edits = st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), min_size=1, max_size=6)


@needs_data
@settings(max_examples=60, deadline=None)
@given(edits=edits, cut=st.one_of(st.none(), st.floats(0, 1)))
def test_damaged_mtn_loads_or_raises_motion_format_error(edits, cut):
    data = bytearray(STAIRS)
    for where, value in edits:
        data[int(where * len(data))] = value
    if cut is not None:
        data = data[: int(cut * len(data))]
    try:
        motion_set, warnings = parse_mtn(bytes(data), "fuzz.mtn")
    except MotionFormatError as exc:
        assert str(exc).startswith("fuzz.mtn")
    else:
        assert motion_set.page_blocks == 255 and isinstance(warnings, list)


@needs_data
@settings(max_examples=60, deadline=None)
@given(page=st.integers(1, 60), edits=st.lists(st.tuples(st.integers(0, PAGE_SIZE - 1), st.integers(0, 255)),
                                               min_size=1, max_size=8))
def test_damaged_motion512_pages_with_fixed_checksums_load_or_raise(page, edits):
    data = bytearray(DARWIN)
    base = page * PAGE_SIZE
    for offset, value in edits:
        data[base + offset] = value
    data[base + 31] = checksum_byte(bytes(data[base:base + PAGE_SIZE]))
    try:
        parse_motion512(bytes(data), "fuzz.bin")
    except MotionFormatError as exc:
        assert str(exc).startswith("fuzz.bin")


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 300) | st.floats(allow_nan=True) | st.text(max_size=5),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)


@settings(max_examples=150, deadline=None)
@given(page=st.dictionaries(st.sampled_from(["number", "name", "next", "exit", "repeat", "speed_rate", "accel",
                                             "compliance", "steps", "extra"]), json_values, max_size=9),
       joints=json_values)
def test_random_project_documents_load_or_raise(page, joints):
    doc = {"format": "maslam-motion", "version": 1, "joints": joints, "pages": [page]}
    try:
        parse_project(json.dumps(doc), "fuzz.json")
    except MotionFormatError as exc:
        assert str(exc).startswith("fuzz.json")


def test_deeply_nested_json_is_a_clear_error():
    with pytest.raises(MotionFormatError, match="nested too deeply"):
        parse_project("[" * 100_000 + "]" * 100_000, "deep.json")


@settings(max_examples=200, deadline=None)
@given(disp=st.integers(-1023, 1023), v_in=st.floats(0, 40), ticks=st.integers(1, 600), accel=st.integers(0, 64),
       zero=st.booleans())
def test_profile_is_monotone_and_lands_on_the_key_frame(disp, v_in, ticks, accel, zero):
    v = np.array([np.copysign(v_in, disp) if disp else 0.0])
    x, v_out = trapezoid_offsets(np.array([float(disp)]), v, np.array([zero]), ticks, accel)
    assert x[-1, 0] == pytest.approx(disp, abs=1e-6)
    steps = np.diff(np.concatenate([[0.0], x[:, 0]]))
    assert np.all(steps * np.sign(disp) >= -1e-9)  # never moves backwards
    if zero:
        assert v_out[0] == 0.0
