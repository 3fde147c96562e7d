"""Project JSON motion format: round trip, atomic save, and clear errors for bad documents."""

from __future__ import annotations

import json
import os

import pytest

from firmware_emu.motion.model import MotionFormatError, MotionPage, MotionSet, MotionStep
from firmware_emu.motion.project_format import (
    dumps_project,
    load_project,
    parse_project,
    save_project,
    to_document,
)


def sample_set() -> MotionSet:
    pages = {
        1: MotionPage(1, [MotionStep({1: 500, 2: 520}, pause=3, time=40)], name="Stand", compliance={1: 5, 2: 6}),
        2: MotionPage(2, [MotionStep({1: 600}, time=10), MotionStep({2: 400}, pause=2, time=12)], name="F_M",
                      next=2, exit=3, repeat=1, speed_rate=1.5, accel=5),
        3: MotionPage(3, [MotionStep({1: 512, 2: 512}, time=20)], name="F_E"),
    }
    return MotionSet("sample", [1, 2], pages, commands={"forward": 2, "stand": 1}, source="sample")


def test_round_trip_through_file(tmp_path):
    path = tmp_path / "set.json"
    save_project(sample_set(), path)
    loaded, warnings = load_project(path)
    assert warnings == []
    assert to_document(loaded) == to_document(sample_set())
    assert loaded.pages[2].steps[1].positions == {2: 400}
    assert loaded.page_by_name("F_E").number == 3
    assert loaded.commands == {"forward": 2, "stand": 1}
    assert loaded.pages[1].slopes == {1: 32, 2: 64}
    assert [p.name for p in tmp_path.iterdir()] == ["set.json"]  # no temporary file left behind


def test_save_is_atomic_when_validation_fails(tmp_path):
    path = tmp_path / "set.json"
    save_project(sample_set(), path)
    before = path.read_bytes()
    bad = sample_set()
    bad.pages[1].steps[0].positions[1] = 2000
    with pytest.raises(MotionFormatError, match="page 1: step 1: position of joint 1 must be 0..1023"):
        save_project(bad, path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["set.json"]


def doc_with(**changes) -> str:
    doc = json.loads(dumps_project(sample_set()))
    for dotted, value in changes.items():
        target = doc
        *parents, last = dotted.split("__")
        for key in parents:
            target = target[int(key)] if key.isdigit() else target[key]
        if value is KeyError:
            del target[last]
        else:
            target[int(last) if last.isdigit() else last] = value
    return json.dumps(doc)


@pytest.mark.parametrize(("changes", "message"), [
    ({"format": "other"}, "format is 'other'"),
    ({"version": 2}, "version 2 is not supported"),
    ({"pages__0__steps__0__pasue": 1}, "page 1: step 1: unknown step keys"),
    ({"pages__0__steps__0__time": 256}, "page 1: step 1: time must be 0..255"),
    ({"pages__1__steps__1__positions": {"x": 3}}, "page 2: step 2: positions key 'x' is not a joint ID"),
    ({"pages__1__steps__1__positions": {"7": 3}}, "page 2: step 2: position for joint 7"),
    ({"pages__1__repeat": 0}, "page 2: repeat must be 1..255"),
    ({"pages__1__speed_rate": 0}, "page 2: speed_rate must be a number"),
    ({"pages__1__next": 300}, "page 2: next must be a page number"),
    ({"pages__0__compliance": {"1": 9}}, "page 1: compliance level of joint 1 must be 1..7"),
    ({"pages__2__number": 1}, "page 1: duplicate page number"),
    ({"pages__0__steps": []}, "page 1: a page needs at least one step"),
    ({"commands": {"forward": 9}}, "command 'forward' starts at page 9"),
    ({"joints": KeyError}, "top-level is missing"),
])
def test_bad_documents_name_file_page_step_and_problem(changes, message):
    with pytest.raises(MotionFormatError) as info:
        parse_project(doc_with(**changes), "bad.json")
    assert message in str(info.value)
    assert str(info.value).startswith("bad.json")


def test_too_many_steps_and_invalid_json():
    doc = json.loads(dumps_project(sample_set()))
    doc["pages"][0]["steps"] = doc["pages"][0]["steps"] * 8
    with pytest.raises(MotionFormatError, match="8 steps; at most 7"):
        parse_project(json.dumps(doc), "x.json")
    with pytest.raises(MotionFormatError, match=r"x.json:3: invalid JSON"):
        parse_project('{\n"format": "maslam-motion",\n,}', "x.json")


def test_dangling_next_is_a_warning_not_an_error():
    doc = json.loads(dumps_project(sample_set()))
    doc["pages"][2]["next"] = 77
    motion_set, warnings = parse_project(json.dumps(doc), "x.json")
    assert warnings == ["page 3: next = 77 is empty or missing (playback ends there)"]
    assert motion_set.pages[3].next == 77


def test_cli_info_on_a_project_file_lists_commands_and_pages(tmp_path, capsys):
    from tools.cli import main as cli_main

    path = tmp_path / "set.json"
    save_project(sample_set(), path)
    assert cli_main(["motion", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "commands: forward -> 2, stand -> 1" in out
    # page 2: (10 + 12 + 2) ticks / 1.5 = 16 ticks = 0.128 s
    assert any(line.split()[:3] == ["2", "F_M", "2"] and "0.128" in line for line in out.splitlines())
    assert cli_main(["motion"]) == 2


def test_unknown_command_kind_is_a_warning():
    doc = json.loads(dumps_project(sample_set()))
    doc["commands"]["moonwalk"] = 1
    _, warnings = parse_project(json.dumps(doc), "x.json")
    assert len(warnings) == 1 and "'moonwalk' is not one of the phone's motion kinds" in warnings[0]
