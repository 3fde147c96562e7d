"""Playback engine behaviour: timing, profile shape, chaining, stop/exit/halt, repeat, speed rate, offsets."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.phonelink import MotionResult
from firmware_emu.motion import (
    MotionPage,
    MotionSet,
    MotionStep,
    PlaybackBusyError,
    PlaybackEngine,
    UnknownPageError,
)
from firmware_emu.motion.playback import trapezoid_offsets


def make_set(*pages: MotionPage, joints=(1, 2), position_max: int = 1023) -> MotionSet:
    motion_set = MotionSet("test", list(joints), {p.number: p for p in pages}, position_max=position_max)
    motion_set.validate()
    return motion_set


def step(time: int, pause: int = 0, **positions: int) -> MotionStep:
    return MotionStep({int(k[1:]): v for k, v in positions.items()}, pause=pause, time=time)


def run(engine: PlaybackEngine, limit: int = 100_000) -> list[dict[int, int]]:
    out = []
    while (goal := engine.tick()) is not None:
        out.append(goal)
        assert len(out) < limit, "playback did not end"
    return out


def engine_for(motion_set: MotionSet, start=None, **kwargs) -> PlaybackEngine:
    engine = PlaybackEngine(motion_set, **kwargs)
    engine.sync_positions(start or {j: 512 for j in motion_set.joints})
    return engine


# ---- profile ---------------------------------------------------------------------------------------------------

def test_step_reaches_key_frame_exactly_at_step_end_and_approaches_monotonically():
    page = MotionPage(1, [step(40, j1=800, j2=100), step(25, j1=300, j2=900)], accel=12)
    engine = engine_for(make_set(page))
    engine.play(1)
    out = run(engine)
    assert len(out) == 65
    assert out[39] == {1: 800, 2: 100}
    assert out[64] == {1: 300, 2: 900}
    first = [g[1] for g in out[:40]]
    assert all(np.diff(first) >= 0)
    assert first[0] >= 512
    second = [g[2] for g in out[40:]]
    assert all(np.diff(second) >= 0)
    assert out[38] != out[39]  # still moving on the tick before the key frame


def test_trapezoid_ramp_is_symmetric_and_cruises_at_constant_speed():
    disp = np.array([300.0, -120.0])
    x, v_end = trapezoid_offsets(disp, np.zeros(2), np.array([True, True]), 50, 10)
    assert x[-1] == pytest.approx(disp)
    assert v_end == pytest.approx([0.0, 0.0])
    # symmetry: x(t) + x(T - t) == disp
    full = np.vstack([np.zeros(2), x])
    assert full + full[::-1] == pytest.approx(np.broadcast_to(disp, full.shape))
    speed = np.diff(full, axis=0)
    cruise = speed[11:39, 0]
    assert cruise == pytest.approx(np.full_like(cruise, cruise[0]))
    assert speed[0, 0] < speed[5, 0] < cruise[0]  # ramping up over the accel ticks


def test_ramp_shrinks_when_step_is_shorter_than_two_ramps():
    disp = np.array([100.0])
    x, _ = trapezoid_offsets(disp, np.zeros(1), np.array([True]), 6, 32)
    speed = np.diff(np.concatenate([[0.0], x[:, 0]]))
    assert x[-1, 0] == pytest.approx(100.0)
    assert speed[:3] == pytest.approx(sorted(speed[:3]))  # accelerating for the first half
    assert speed[3:] == pytest.approx(sorted(speed[3:], reverse=True))  # braking for the second half
    assert speed == pytest.approx(speed[::-1])


def test_engine_ramp_is_symmetric_in_integer_output():
    page = MotionPage(1, [step(60, j1=812, j2=212)], accel=15)
    engine = engine_for(make_set(page))
    engine.play(1)
    out = [512] + [g[1] for g in run(engine)]
    for t in range(len(out)):
        assert abs((out[t] - 512) - (812 - out[len(out) - 1 - t])) <= 1


def speed_at_boundary(out: list[dict[int, int]], boundary: int, joint: int) -> int:
    """Position change over the tick into and the tick out of a key frame at output index `boundary`."""
    return out[boundary + 1][joint] - out[boundary - 1][joint]


def test_joint_keeps_moving_through_key_frame_when_direction_continues():
    page = MotionPage(1, [step(30, j1=600, j2=600), step(30, j1=700, j2=500)], accel=10)
    engine = engine_for(make_set(page))
    engine.play(1)
    out = run(engine)
    assert out[29] == {1: 600, 2: 600}
    assert speed_at_boundary(out, 29, 1) >= 4  # joint 1 continues upward at cruise speed
    assert abs(speed_at_boundary(out, 29, 2)) <= 1  # joint 2 reverses: it stops at the key frame
    assert out[-1] == {1: 700, 2: 500}
    assert out[-2][1] >= 699  # stops before the last step's end: the final ticks move little


def test_joint_stops_before_a_pause_even_if_direction_continues():
    page = MotionPage(1, [step(30, pause=5, j1=600), step(30, j1=700)], accel=10)
    engine = engine_for(make_set(page))
    engine.play(1)
    out = run(engine)
    assert [g[1] for g in out[29:35]] == [600] * 6
    assert out[28][1] >= 599  # decelerated into the key frame


def test_undriven_joint_holds_its_target():
    page = MotionPage(1, [step(10, j1=600, j2=700), step(10, j1=650)], accel=2)
    engine = engine_for(make_set(page))
    engine.play(1)
    out = run(engine)
    assert [g[2] for g in out[10:]] == [700] * 10


# ---- timing ----------------------------------------------------------------------------------------------------

def test_page_takes_sum_of_times_and_pauses_times_repeat():
    page = MotionPage(1, [step(20, pause=7, j1=600), step(13, pause=0, j1=500)], repeat=3, accel=4)
    engine = engine_for(make_set(page))
    engine.play(1)
    ticks = 0
    ends = []
    while engine.tick() is not None:
        ticks += 1
        ends += [ticks for e in engine.pop_events() if e.kind == "page_end"]
    assert ends == [40, 80, 120]
    assert ticks == 120 == page.duration_ticks()
    assert not engine.busy


def test_speed_rate_divides_both_time_and_pause():
    slow = MotionPage(1, [step(40, pause=20, j1=600), step(30, pause=10, j1=500)], speed_rate=1.0)
    fast = MotionPage(2, [step(40, pause=20, j1=600), step(30, pause=10, j1=500)], speed_rate=2.0)
    odd = MotionPage(3, [step(10, pause=0, j1=600)] * 3, speed_rate=2.7)
    motion_set = make_set(slow, fast, odd)
    assert fast.schedule() == [(20, 10), (15, 5)]
    assert slow.duration_ticks() == 100 and fast.duration_ticks() == 50
    # cumulative rounding: 30 / 2.7 = 11.1 -> 11 ticks in total, not 3 * round(3.7) = 12
    assert odd.duration_ticks() == 11
    for number in (1, 2, 3):
        engine = engine_for(motion_set)
        engine.play(number)
        assert len(run(engine)) == motion_set.pages[number].duration_ticks()
    engine = engine_for(motion_set)
    engine.play(2)
    out = run(engine)
    assert [g[1] for g in out[19:30]] == [600] * 11  # key frame reached at tick 20, held for the 10 pause ticks


def test_tick_parameter_does_not_change_tick_counts():
    page = MotionPage(1, [step(25, pause=5, j1=600)])
    engine = engine_for(make_set(page), tick_us=7800)
    assert engine.tick_us == 7800
    engine.play(1)
    assert len(run(engine)) == 30


# ---- chaining --------------------------------------------------------------------------------------------------

def walking_set() -> MotionSet:
    # 10 start -> 11 middle <-> 12 middle loop; exit of each middle page is the end page 13
    return make_set(
        MotionPage(10, [step(10, j1=550)], next=11, exit=13, accel=2),
        MotionPage(11, [step(10, j1=600), step(10, j1=650)], next=12, exit=13, accel=2),
        MotionPage(12, [step(10, j1=600), step(10, j1=550)], next=11, exit=13, accel=2),
        MotionPage(13, [step(10, j1=512)], next=0, exit=0, accel=2),
        MotionPage(20, [step(5, j1=700)], next=21),
        MotionPage(21, [step(5, j1=710)], next=0),
    )


def page_sequence(engine: PlaybackEngine, stop_after_ticks: int | None = None):
    pages, done, ticks = [], [], 0
    while engine.tick() is not None:
        ticks += 1
        for event in engine.pop_events():
            (pages if event.kind == "page_end" else done).append(event)
        if stop_after_ticks is not None and ticks == stop_after_ticks:
            engine.stop()
    for event in engine.pop_events():
        (pages if event.kind == "page_end" else done).append(event)
    return [e.page for e in pages], done, ticks


def test_next_chaining_plays_each_page_then_ends():
    engine = engine_for(walking_set())
    engine.play(20)
    pages, done, ticks = page_sequence(engine)
    assert pages == [20, 21] and ticks == 10
    assert [(d.page, d.result, d.steps) for d in done] == [(20, MotionResult.COMPLETED, 0)]


def test_count_stops_looping_chain_after_that_many_middle_pages_then_plays_exit():
    engine = engine_for(walking_set())
    assert engine.looping_pages == {11, 12}
    engine.play(10, count=3)
    pages, done, ticks = page_sequence(engine)
    assert pages == [10, 11, 12, 11, 13]
    assert ticks == 10 + 3 * 20 + 10
    assert [(d.page, d.result, d.steps) for d in done] == [(10, MotionResult.COMPLETED, 3)]


def test_stop_finishes_current_page_then_exit_page():
    engine = engine_for(walking_set())
    engine.play(10, count=0)
    pages, done, ticks = page_sequence(engine, stop_after_ticks=10 + 20 * 4 + 3)  # during the 5th middle page
    assert pages == [10, 11, 12, 11, 12, 11, 13]
    assert done[0].result == MotionResult.STOPPED and done[0].steps == 5
    assert ticks == 10 + 5 * 20 + 10


def test_stop_with_no_exit_ends_after_current_page():
    engine = engine_for(walking_set())
    engine.play(20)
    engine.tick()
    engine.stop()
    pages, done, ticks = page_sequence(engine)
    assert pages == [20] and ticks == 4
    assert done[0].result == MotionResult.STOPPED


def test_halt_ends_immediately_holding_last_position():
    engine = engine_for(walking_set())
    engine.play(10, count=0)
    last = None
    for _ in range(15):
        last = engine.tick()
    engine.halt()
    assert not engine.busy and engine.tick() is None
    events = engine.pop_events()
    assert [(e.kind, e.page) for e in events] == [("page_end", 10), ("done", 10)]
    assert events[-1].result == MotionResult.HALTED
    engine.play(13)
    first = engine.tick()
    assert abs(first[1] - last[1]) <= 3  # the next motion starts from where the halt left the joint


def test_play_errors_and_busy():
    engine = engine_for(walking_set())
    with pytest.raises(UnknownPageError):
        engine.play(99)
    with pytest.raises(ValueError):
        engine.play(10, count=-1)
    engine.play(10)
    assert engine.busy and engine.current_page == 10
    with pytest.raises(PlaybackBusyError):
        engine.play(20)


def test_offsets_are_added_and_output_clamped():
    page = MotionPage(1, [step(4, j1=1020, j2=5)], accel=0)
    engine = engine_for(make_set(page), start={1: 1020 + 10, 2: 5 - 10}, offsets={1: 10, 2: -10})
    engine.play(1)
    out = run(engine)
    assert out[-1] == {1: 1023, 2: 0}
    assert all(0 <= v <= 1023 for g in out for v in g.values())


def test_compliance_slopes_exposed_per_page():
    a = MotionPage(1, [step(3, j1=600)], next=2, compliance={1: 5, 2: 5})
    b = MotionPage(2, [step(3, j1=610)], next=3, compliance={1: 5, 2: 5})
    c = MotionPage(3, [step(3, j1=620)], compliance={1: 7, 2: 4})
    engine = engine_for(make_set(a, b, c))
    engine.play(1)
    assert engine.pop_slopes() == {1: 32, 2: 32} == engine.slopes
    seen = []
    while engine.tick() is not None:
        seen.append(engine.pop_slopes())
    assert [s for s in seen if s] == [{1: 128, 2: 16}]


def test_stop_during_last_step_still_goes_to_exit_after_the_page():
    engine = engine_for(walking_set())
    engine.play(10, count=0)
    # page 10 ends at tick 10; page 11's last step runs over ticks 21..30, after the look-ahead chose page 12
    pages, done, ticks = page_sequence(engine, stop_after_ticks=25)
    assert pages == [10, 11, 13]
    assert ticks == 10 + 20 + 10
    assert done[0].result == MotionResult.STOPPED and done[0].steps == 1


def test_stop_and_halt_when_idle_do_nothing():
    engine = engine_for(walking_set())
    engine.stop()
    engine.halt()
    assert engine.pop_events() == [] and engine.tick() is None and engine.current_page is None
