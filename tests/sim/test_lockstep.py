"""`maslam run --procs N`: the lockstep run over processes gives the single-process run's metrics.json."""

import json

import pytest

from bridge.auth import MissionKey
from bridge.errors import UsageError
from sim import lockstep
from sim.mission import Mission, MissionConfig
from world.arena import load_arena


def _config(**kw) -> MissionConfig:
    base = dict(arena=load_arena("arena1"), agents=2, minutes=0.2, seed=3, deploy_interval_s=1.0)
    base.update(kw)
    return MissionConfig(**base)


def _one_process(cfg: MissionConfig) -> dict:
    mission = Mission(cfg)
    try:
        return mission.run()
    finally:
        mission.close()


def test_two_processes_give_the_single_process_metrics():
    single = _one_process(_config())
    with lockstep.coordinator(_config(), 2, MissionKey.generate()) as mission:
        assert [r.index for r in mission.robots] == [0]  # robot 1 runs in the worker
        split = mission.run()
    assert single["per_robot"][1]["deployed_at_s"] is not None, "both robots were out"
    assert single["per_robot"][0]["team_bytes_sent"] > 0, "the team radio was used across the processes"
    assert json.dumps(split, sort_keys=True) == json.dumps(single, sort_keys=True)


def test_more_processes_than_robots_is_refused():
    with pytest.raises(UsageError, match="--procs 3"), lockstep.coordinator(_config(), 3, MissionKey.generate()):
        pass


def test_robots_are_dealt_round_robin():
    assert [lockstep.robots_of(p, 3, 8) for p in range(3)] == [[0, 3, 6], [1, 4, 7], [2, 5]]


def test_a_settings_message_round_trips():
    cfg = _config(leave={"Storm": 5.0}, features=frozenset({"fatten"}), cover_minutes=1.0)
    back = lockstep.config_from_message(json.loads(json.dumps(lockstep.config_message(cfg))))
    assert back.arena.to_text() == cfg.arena.to_text()
    for name in ("agents", "minutes", "seed", "leave", "features", "cover_minutes", "deploy_interval_s", "faults"):
        assert getattr(back, name) == getattr(cfg, name)
