"""A run kept going past its minutes only to time the cover (MissionConfig.cover_minutes)."""

import pytest

from sim.mission import Mission, MissionConfig
from world.arena import load_arena, parse_arena_text

WALL_AHEAD = parse_arena_text("name: wallahead\n.....\n.WWW.\n.....\n.....\n..S..\n.....\n", "wallahead.txt")


def _run(cfg: MissionConfig) -> tuple[Mission, dict]:
    mission = Mission(cfg)
    try:
        return mission, mission.run()
    finally:
        mission.close()


def test_a_run_past_its_minutes_times_the_cover_and_stops_there():
    _, at_minutes = _run(MissionConfig(arena=WALL_AHEAD, agents=1, minutes=0.01, seed=5))
    assert at_minutes["time_to_cover_s"] is None and at_minutes["cover_horizon_s"] == pytest.approx(0.6)
    mission, metrics = _run(MissionConfig(arena=WALL_AHEAD, agents=1, minutes=0.01, seed=5, cover_minutes=1.0))
    ttc = metrics["time_to_cover_s"]
    assert ttc is not None and 0.6 < ttc <= 60
    assert metrics["cover_horizon_s"] == 60 and metrics["sim_seconds"] == pytest.approx(0.6)
    assert mission.clock.now_s == pytest.approx(ttc, abs=1e-6)  # covered: no need to go on
    # everything else is what the run had at its minutes
    assert {k: v for k, v in metrics.items() if k not in ("time_to_cover_s", "cover_horizon_s")} == \
        {k: v for k, v in at_minutes.items() if k not in ("time_to_cover_s", "cover_horizon_s")}


def test_a_run_that_does_not_cover_goes_on_to_the_horizon_and_no_further():
    mission, metrics = _run(MissionConfig(arena=load_arena("arena1"), agents=1, minutes=0.01, seed=1,
                                          cover_minutes=0.05))
    assert metrics["time_to_cover_s"] is None and metrics["cover_horizon_s"] == pytest.approx(3.0)
    assert mission.clock.now_s == pytest.approx(3.0)
    assert all(t <= 0.6 for t, _ in metrics["coverage_curve"])
