"""The project's own motion set (motions/humanoid.json) through the loader and the engine, command by command."""

from __future__ import annotations

import pytest

from bridge.phonelink import MotionResult
from firmware_emu.motion import PlaybackEngine, load_motion_file
from firmware_emu.motion.model import COMMAND_KINDS
from motions import default_motion_path


@pytest.fixture(scope="module")
def project_set():
    motion_set, warnings = load_motion_file(default_motion_path())
    assert warnings == []
    return motion_set


def test_every_command_kind_has_a_start_page(project_set):
    assert set(project_set.commands) == set(COMMAND_KINDS)


@pytest.mark.parametrize("kind", COMMAND_KINDS)
@pytest.mark.parametrize("count", [1, 3])
def test_command_plays_count_middle_pages_and_takes_the_sum_of_its_pages(project_set, kind, count):
    engine = PlaybackEngine(project_set)
    engine.sync_positions({j: 512 for j in project_set.joints})
    start = project_set.commands[kind]
    engine.play(start, count=count)
    ticks, ends = 0, []
    while (goal := engine.tick()) is not None:
        ticks += 1
        assert set(goal) == set(project_set.joints) and all(0 <= v <= 1023 for v in goal.values())
        ends += engine.pop_events()
    ends += engine.pop_events()
    page_ends = [e.page for e in ends if e.kind == "page_end"]
    done = [e for e in ends if e.kind == "done"]
    assert ticks == sum(project_set.pages[p].pass_ticks() for p in page_ends)
    middles = [p for p in page_ends if p in engine.looping_pages]
    expected = count if engine.looping_pages & set(page_ends) else 0
    assert len(middles) == expected
    assert [(d.page, d.result, d.steps) for d in done] == [(start, MotionResult.COMPLETED, expected)]
