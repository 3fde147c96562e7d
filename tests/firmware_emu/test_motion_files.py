"""Loaders on the shared third-party files (RoboPlus .mtn 1.00/1.01, Motion512) and on damaged copies of them."""

from __future__ import annotations

import json

import pytest

from firmware_emu.motion import MotionFormatError, load_motion_file
from firmware_emu.motion.motion512 import PAGE_SIZE, bad_pages, checksum_byte, parse_motion512
from firmware_emu.motion.mtn import BOM, checksum, parse_mtn, read_envelope
from firmware_emu.motion.project_format import save_project
from helpers import MTN
from tools.cli import main as cli_main

DATA = MTN
pytestmark = pytest.mark.skipif(DATA is None, reason="shared third-party data not available")
V100 = "bio_prm_humanoidtypea_v100.mtn"
V101 = "bio_prm_humanoidtypea_v101.mtn"
STAIRS = "stairs_no_trailer.mtn"
DARWIN = "darwin_motion_4096.bin"


def raw(name: str) -> bytes:
    return (DATA / name).read_bytes()


# ---- RoboPlus .mtn -------------------------------------------------------------------------------------------

def test_v100_loads_with_225_pages_1466_steps_and_reports_missing_bom_and_newline():
    motion_set, warnings = load_motion_file(DATA / V100)
    assert motion_set.page_blocks == 255
    assert len(motion_set.pages) == 225
    assert motion_set.step_count() == 1466
    assert motion_set.joints == list(range(1, 19))
    assert any("no UTF-8 BOM" in w for w in warnings)
    assert any("newline follows the trailer" in w for w in warnings)
    assert not any("trailer" in w and "no checksum" in w for w in warnings)
    envelope = read_envelope(raw(V100))
    assert (envelope.bom, envelope.trailer, envelope.newline_after_trailer) == (False, 0x99DC, True)
    assert envelope.trailer_ok and envelope.computed == 0x99DC  # checksum counts the BOM the file lost


def test_v101_has_bom_matching_trailer_and_14_more_pages():
    v101, warnings = load_motion_file(DATA / V101)
    v100, _ = load_motion_file(DATA / V100)
    assert warnings == []
    envelope = read_envelope(raw(V101))
    assert (envelope.bom, envelope.trailer, envelope.newline_after_trailer) == (True, 0x3D23, False)
    assert envelope.trailer == checksum(raw(V101)[:-2])
    assert v101.page_blocks == 255
    assert set(v101.pages) - set(v100.pages) == set(range(226, 240))


def test_no_trailer_file_loads_with_a_warning():
    motion_set, warnings = load_motion_file(DATA / STAIRS)
    assert motion_set.page_blocks == 255 and motion_set.pages
    assert warnings == ["no checksum trailer after the last page_end (RoboPlus would refuse this file)"]


def test_slots_map_to_servo_ids_and_seconds_to_ticks():
    motion_set, _ = load_motion_file(DATA / V100)
    bow = motion_set.page_by_name("Bow")
    assert bow.number == 1
    first = bow.steps[0]
    # step=512 335 688 279 744 462 561 353 670 508 515 347 676 282 741 617 406 508 515 ... 0.000 0.296
    assert first.positions[1] == 335 and first.positions[2] == 688 and first.positions[18] == 515
    assert set(first.positions) == set(range(1, 19))
    assert (first.pause, first.time) == (0, 37)
    assert bow.steps[2].pause == 62 and bow.steps[2].time == 125
    blocking = motion_set.page_by_name("R blocking")
    assert (blocking.number, blocking.next, blocking.exit, blocking.repeat, blocking.speed_rate, blocking.accel) == \
        (14, 14, 15, 1, 1.2, 4)
    assert motion_set.pages[1].slopes[1] == 32
    assert motion_set.page_by_name("B getup").number == 28  # trailing blanks in the name are dropped


def test_wrong_trailer_is_refused():
    data = bytearray(raw(V101))
    data[-1] ^= 0x01
    with pytest.raises(MotionFormatError, match="trailer 0x3D22 does not match the checksum 0x3D23"):
        parse_mtn(bytes(data), "t.mtn")
    edited = raw(V101).replace(b"name=Bow", b"name=Bop", 1)
    with pytest.raises(MotionFormatError, match="does not match"):
        parse_mtn(edited, "t.mtn")


def test_trailer_variants_are_reported():
    data = raw(V101)
    _, warnings = parse_mtn(data[:-2], "t.mtn")
    assert warnings == ["no checksum trailer after the last page_end (RoboPlus would refuse this file)"]
    _, warnings = parse_mtn(data + b"\n", "t.mtn")
    assert warnings == ["a newline follows the trailer"]
    no_bom = data[len(BOM):]
    _, warnings = parse_mtn(no_bom, "t.mtn")
    assert warnings == ["no UTF-8 BOM (RoboPlus writes one); trailer checked as if it were there"]


def replace_line(data: bytes, line_no: int, new: bytes) -> bytes:
    lines = data.split(b"\n")
    lines[line_no - 1] = new
    return b"\n".join(lines)


def line_number(data: bytes, prefix: bytes, nth: int = 1) -> int:
    count = 0
    for number, line in enumerate(data.split(b"\n"), start=1):
        if line.startswith(prefix):
            count += 1
            if count == nth:
                return number
    raise AssertionError(prefix)


@pytest.mark.parametrize(("prefix", "new", "message"), [
    (b"version=", b"version=2.00", "version 2.00 not supported"),
    (b"step=", b"step=512 1 2 3 0.0 0.1", "step needs 26 positions, PAUSE and TIME (28 values), got 6"),
    (b"step=", b"step=" + b"512 " * 26 + b"x 0.1", "PAUSE 'x' is not a number of seconds"),
    (b"step=", b"step=" + b"1024 " * 26 + b"0 0.1", "step position[0] = 1024 is outside 0..1023"),
    (b"step=", b"step=" + b"512 " * 26 + b"0 2.048", "TIME 2.048 s is longer than 255 ticks"),
    (b"play_param=", b"play_param=0 0 1 fast 32", "play_param values must be numbers"),
    (b"compliance=", b"compliance=5 5", "compliance needs 26 values, got 2"),
    (b"name=", b"colour=red", "unknown page key 'colour'"),
])
def test_bad_lines_are_reported_with_line_number_and_page(prefix, new, message):
    data = raw(STAIRS)
    number = line_number(data, prefix)
    with pytest.raises(MotionFormatError) as info:
        parse_mtn(replace_line(data, number, new), "bad.mtn")
    assert message in str(info.value)
    assert f"bad.mtn:{number}" in str(info.value)


def test_page_block_count_must_be_255():
    data = raw(STAIRS)
    last_begin = data.rfind(b"page_begin")
    with pytest.raises(MotionFormatError, match="254 page blocks; a RoboPlus motion file has exactly 255"):
        parse_mtn(data[:last_begin], "short.mtn")
    with pytest.raises(MotionFormatError, match="open.mtn:2306: 17 unexpected bytes after the last page_end"):
        parse_mtn(data[:data.rfind(b"page_end")] + b"page_end\n" + b"page_begin\nname=\n", "open.mtn")
    with pytest.raises(MotionFormatError, match="no page_end line"):
        parse_mtn(b"type=motion\nversion=1.00\n", "empty.mtn")


def test_more_than_seven_steps_is_an_error():
    data = raw(STAIRS)
    number = line_number(data, b"step=")
    lines = data.split(b"\n")
    lines[number:number] = [lines[number - 1]] * 7
    with pytest.raises(MotionFormatError, match="more than 7 steps in a page"):
        parse_mtn(b"\n".join(lines), "many.mtn")


# ---- Motion512 -----------------------------------------------------------------------------------------------

def test_motion512_loads_with_checked_pages_and_4096_positions():
    motion_set, warnings = load_motion_file(DATA / DARWIN)
    assert bad_pages(raw(DARWIN)) == []
    assert warnings == []
    assert motion_set.joints == list(range(1, 21))
    assert motion_set.position_max == 4095
    init = motion_set.pages[1]
    assert (init.name, len(init.steps), init.repeat, init.speed_rate, init.accel) == ("init", 2, 1, 1.0, 32)
    assert init.steps[0].positions[1] == 1498 and init.steps[0].time == 125
    assert motion_set.pages[23].speed_rate == pytest.approx(21 / 32)
    assert motion_set.pages[17].next == 18
    assert motion_set.pages[9].compliance[3] == 7 and motion_set.pages[9].compliance[5] == 5  # 0x77, 0x55
    assert 7 not in motion_set.pages  # a page with 0 steps is empty


def test_motion512_bad_page_checksum_is_reported_by_page():
    data = bytearray(raw(DARWIN))
    data[9 * PAGE_SIZE + 70] ^= 0x10
    data[17 * PAGE_SIZE + 3] += 1
    with pytest.raises(MotionFormatError, match=r"wrong on 2 page\(s\): 9 \(sum 0x[0-9A-F]{2}\), 17 \(sum 0x00\)"):
        parse_motion512(bytes(data), "bad.bin")
    motion_set, warnings = parse_motion512(bytes(data), "bad.bin", skip_bad_pages=True)
    assert 9 not in motion_set.pages and 17 not in motion_set.pages and 1 in motion_set.pages
    assert "those pages skipped" in warnings[0]
    page = bytes(data[9 * PAGE_SIZE:10 * PAGE_SIZE])
    fixed = page[:31] + bytes([checksum_byte(page)]) + page[32:]
    assert sum(fixed) & 0xFF == 0xFF


def test_motion512_flags_and_size():
    data = bytearray(raw(DARWIN))
    base = 2 * PAGE_SIZE + 64  # page 2, step 1
    data[base + 2 * 3:base + 2 * 3 + 2] = (0x4000 | 100).to_bytes(2, "little")  # joint 3 not driven
    data[base + 2 * 4:base + 2 * 4 + 2] = (0x2000 | 1500).to_bytes(2, "little")  # joint 4 torque off
    data[2 * PAGE_SIZE + 31] = 0
    data[2 * PAGE_SIZE + 31] = checksum_byte(bytes(data[2 * PAGE_SIZE:3 * PAGE_SIZE]))
    motion_set, _ = parse_motion512(bytes(data), "flags.bin")
    first = motion_set.pages[2].steps[0]
    assert 3 not in first.positions
    assert first.positions[4] == 1500 and first.torque_off == frozenset({4})
    with pytest.raises(MotionFormatError, match="131071 bytes; a Motion512 file is 256 pages x 512"):
        parse_motion512(bytes(data[:-1]), "short.bin")


# ---- dispatch and CLI ----------------------------------------------------------------------------------------

def test_loader_dispatches_by_content_not_name(tmp_path):
    renamed = tmp_path / "typea.txt"
    renamed.write_bytes(raw(V101))
    motion_set, _ = load_motion_file(renamed)
    assert len(motion_set.pages) == 239
    json_path = tmp_path / "set.data"
    save_project(motion_set, json_path)
    again, _ = load_motion_file(json_path)
    assert again.pages.keys() == motion_set.pages.keys()
    assert again.pages[36].steps == motion_set.pages[36].steps
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(MotionFormatError, match="junk.bin: not a motion file I know .*this one is 100"):
        load_motion_file(junk)


def test_cli_info_lists_pages_with_duration(capsys):
    assert cli_main(["motion", "info", str(DATA / V100), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["page_blocks"] == 255 and doc["pages_used"] == 225 and doc["steps"] == 1466
    rows = {row["number"]: row for row in doc["pages"]}
    # Bow: times 0.296+0.496+1.000+1.000+0.296+0.400 s plus a 0.496 s pause, rate 1.0
    assert rows[1] == {"number": 1, "name": "Bow", "steps": 6, "repeat": 1, "speed_rate": 1.0,
                       "duration_ticks": 498, "duration_s": 3.984, "next": 0, "exit": 0}
    assert rows[14]["next"] == 14 and rows[14]["exit"] == 15
    assert cli_main(["motion", "info", str(DATA / DARWIN)]) == 0
    text = capsys.readouterr().out
    assert "   1  init" in text and "45 pages with steps" in text


def test_cli_bad_file_is_exit_2_with_clear_message(tmp_path, capsys):
    bad = tmp_path / "bad.mtn"
    bad.write_bytes(raw(V101)[:-1] + b"\x00")
    assert cli_main(["motion", "info", str(bad)]) == 2
    assert "does not match the checksum" in capsys.readouterr().err
    assert cli_main(["motion", "info", str(tmp_path / "missing.mtn")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_cli_convert_writes_a_loadable_project_file(tmp_path, capsys):
    out = tmp_path / "typea.json"
    assert cli_main(["motion", "convert", str(DATA / V100), str(out), "--joints", "1,2,3"]) == 0
    motion_set, _ = load_motion_file(out)
    assert motion_set.joints == [1, 2, 3] and len(motion_set.pages) == 225
    assert cli_main(["motion", "convert", str(DATA / DARWIN), str(tmp_path / "d.json")]) == 2
    assert "0..1023" in capsys.readouterr().err


def test_blank_lines_or_no_newline_at_the_end_mean_no_trailer():
    data = raw(STAIRS)
    for ending in (b"\n\n", b"\n\n\n", b"\r\n"):
        _, warnings = parse_mtn(data + ending, "t.mtn")
        assert warnings == ["no checksum trailer after the last page_end (RoboPlus would refuse this file)"]
    motion_set, warnings = parse_mtn(data.rstrip(b"\n"), "t.mtn")
    assert motion_set.page_blocks == 255 and "no checksum trailer" in warnings[0]
    with pytest.raises(MotionFormatError, match="not followed by a line break"):
        parse_mtn(data.rstrip(b"\n") + b"xy", "t.mtn")
