"""Playing the type-A humanoid's own pages: each takes the time its file implies; walking chains and limits."""

from __future__ import annotations

import pytest

from bridge.phonelink import MotionResult
from firmware_emu.motion import PlaybackEngine, load_motion_file
from helpers import MTN

DATA = MTN
pytestmark = pytest.mark.skipif(DATA is None, reason="shared third-party data not available")


@pytest.fixture(scope="module")
def typea():
    motion_set, _ = load_motion_file(DATA / "bio_prm_humanoidtypea_v100.mtn")
    return motion_set


def implied_ticks_per_page() -> dict[int, tuple[int, int]]:
    """(one pass in ticks, repeat) straight from the text: Σ(pause + time) seconds / speed rate / 8 ms."""
    out, page, seconds, rate, repeat = {}, 0, 0.0, 1.0, 1
    for line in (DATA / "bio_prm_humanoidtypea_v100.mtn").read_bytes().decode("utf-8", "replace").splitlines():
        if line.startswith("page_begin"):
            page, seconds = page + 1, 0.0
        elif line.startswith("play_param="):
            fields = line.split("=")[1].split()
            repeat, rate = int(fields[2]), float(fields[3])
        elif line.startswith("step="):
            fields = line.split()
            seconds += float(fields[-2]) + float(fields[-1])
        elif line.startswith("page_end") and seconds:
            out[page] = (int(seconds / rate / 0.008 + 0.5), repeat)
    return out


def ticks_to_page_ends(engine: PlaybackEngine, page: int, passes: int) -> list[int]:
    ends, ticks = [], 0
    engine.play(page)
    while len(ends) < passes:
        goal = engine.tick()
        assert goal is not None
        assert all(0 <= v <= engine.motion_set.position_max for v in goal.values())
        ticks += 1
        ends += [ticks for e in engine.pop_events() if e.kind == "page_end"]
    engine.halt()
    engine.pop_events()
    return ends


def test_every_page_plays_for_the_time_the_file_implies(typea):
    implied = implied_ticks_per_page()
    assert len(implied) == 225
    engine = PlaybackEngine(typea)
    engine.sync_positions({j: 512 for j in typea.joints})
    for number, (pass_ticks, repeat) in implied.items():
        ends = ticks_to_page_ends(engine, number, repeat)
        assert ends == [pass_ticks * (k + 1) for k in range(repeat)], typea.pages[number].name


@pytest.mark.parametrize(("name", "seconds"), [
    ("Bow", 3.984),  # rate 1.0: times 0.296 + 0.496 + 1.000 + 1.000 + 0.296 + 0.400 s, one 0.496 s pause
    ("Scratch head", 4.360),  # rate 0.8: slower than stored
    ("Bravo", 2.656),  # rate 1.5: 3.984 s stored
])
def test_named_pages_take_their_seconds(typea, name, seconds):
    page = typea.page_by_name(name)
    engine = PlaybackEngine(typea)
    ends = ticks_to_page_ends(engine, page.number, 1)
    assert ends[0] * 0.008 == pytest.approx(seconds)


def test_key_frames_are_hit_exactly_at_step_ends(typea):
    bow = typea.page_by_name("Bow")
    engine = PlaybackEngine(typea)
    engine.sync_positions({j: 512 for j in typea.joints})
    engine.play(bow.number)
    out = []
    while (goal := engine.tick()) is not None:
        out.append(goal)
    t = 0
    for step, (move, pause) in zip(bow.steps, bow.schedule(), strict=True):
        t += move
        assert out[t - 1] == step.positions
        t += pause
        assert out[t - 1] == step.positions
    assert len(out) == t


def test_forward_walk_counts_middle_pages_and_ends_through_end_pages(typea):
    start = typea.page_by_name("F_S_L").number
    engine = PlaybackEngine(typea)
    engine.sync_positions(typea.pages[start].steps[0].positions)
    engine.play(start, count=4)
    pages, done = [], []
    while engine.tick() is not None:
        for event in engine.pop_events():
            (pages if event.kind == "page_end" else done).append(event)
    done += [e for e in engine.pop_events() if e.kind == "done"]
    assert [e.page for e in pages] == [32, 33, 38, 39, 36, 37, 42, 43]
    assert [e.steps for e in pages] == [0, 0, 1, 2, 3, 4, 4, 4]
    assert [(d.page, d.result, d.steps) for d in done] == [(32, MotionResult.COMPLETED, 4)]
    assert {36, 37, 38, 39} <= engine.looping_pages


def test_looping_page_runs_until_stop_then_plays_exit(typea):
    blocking = typea.page_by_name("R blocking")  # next = itself, exit = 15
    engine = PlaybackEngine(typea)
    engine.play(blocking.number)
    for _ in range(blocking.pass_ticks() * 5):
        assert engine.tick() is not None
    assert engine.busy and engine.current_page == 14
    engine.stop()
    while engine.tick() is not None:
        pass
    events = engine.pop_events()
    assert [e.page for e in events if e.kind == "page_end"][-2:] == [14, 15]
    assert events[-1].result == MotionResult.STOPPED and events[-1].steps >= 5


def test_replaying_a_walk_on_one_engine_matches_a_fresh_engine(typea):
    """Planned steps are memoised; a second walk (cache warm) must send exactly what a fresh engine sends."""
    start = typea.page_by_name("F_S_L").number

    def walk(engine: PlaybackEngine) -> list[dict[int, int]]:
        engine.sync_positions({j: 512 for j in typea.joints})
        engine.play(start, count=6)
        out = []
        while (goal := engine.tick()) is not None:
            out.append(goal)
        return out

    warm = PlaybackEngine(typea)
    first = walk(warm)
    second = walk(warm)
    fresh = walk(PlaybackEngine(typea))
    assert first == second == fresh
    assert len(first) > 100


@pytest.mark.parametrize("number", [1, 23, 29, 55, 237])
def test_motion512_pages_take_their_time_at_the_speed_byte_rate(number):
    motion_set, _ = load_motion_file(DATA / "darwin_motion_4096.bin")
    page = motion_set.pages[number]
    stored = sum(step.time + step.pause for step in page.steps)
    speed_byte = round(page.speed_rate * 32)
    expected_pass = (2 * stored * 32 + speed_byte) // (2 * speed_byte)  # stored ticks / (speed / 32), rounded
    engine = PlaybackEngine(motion_set)
    ends = ticks_to_page_ends(engine, number, page.repeat)
    assert ends == [expected_pass * (k + 1) for k in range(page.repeat)]
    assert engine.motion_set.position_max == 4095
