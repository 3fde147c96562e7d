"""`maslam run --procs N`: the lockstep run over processes gives the single-process run's metrics.json."""

import json
import subprocess
import sys
import time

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


@pytest.fixture(scope="module")
def single() -> dict:
    return _one_process(_config())


def test_two_processes_give_the_single_process_metrics(single):
    with lockstep.coordinator(_config(), 2, MissionKey.generate()) as mission:
        assert [r.index for r in mission.robots] == [0]  # robot 1 runs in the worker
        split = mission.run()
    assert single["per_robot"][1]["deployed_at_s"] is not None, "both robots were out"
    assert single["per_robot"][0]["team_bytes_sent"] > 0, "the team radio was used across the processes"
    assert json.dumps(split, sort_keys=True) == json.dumps(single, sort_keys=True)


def test_under_link_faults_the_counters_add_up_over_the_processes():
    from sim.assembly import LinkFaults

    faults = LinkFaults(irda_ber=2e-4, radio_loss=0.2)
    single = _one_process(_config(minutes=0.15, faults=faults))
    with lockstep.coordinator(_config(minutes=0.15, faults=faults), 2, MissionKey.generate()) as mission:
        split = mission.run()
    assert single["faults"]["irda_bits_flipped"] > 0 and single["faults"]["radio_air_us"] > 0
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


def test_a_worker_started_by_hand_joins_through_the_announced_endpoint(single, tmp_path):
    """Other hosts: the run waits for `maslam worker` processes started by hand with its endpoint and key file
    (here on loopback, with the endpoint the run announces)."""
    key = MissionKey.generate()
    key_file = key.write(tmp_path / "mission.key")
    workers = []

    def start_worker(endpoint: str, run: str) -> None:
        assert endpoint.startswith("tcp/127.0.0.1:")
        workers.append(subprocess.Popen([sys.executable, "-m", "tools.cli", "worker", "--connect", endpoint,
                                         "--run", run, "--proc", "1", "--key-file", str(key_file)]))

    try:
        with lockstep.coordinator(_config(), 2, key, spawn=False, announce=start_worker) as mission:
            split = mission.run()
        assert workers[0].wait(timeout=60) == 0
    finally:
        for w in workers:
            if w.poll() is None:
                w.kill()
                w.wait()
    assert json.dumps(split, sort_keys=True) == json.dumps(single, sort_keys=True)


def test_barrier_messages_under_another_key_are_dropped_and_counted():
    """Barrier messages are sealed under the run's key: one sealed under another key never reaches the inbox."""
    from bridge import zenoh_conf

    with zenoh_conf.linked_sessions(2) as (a, b):
        ours, theirs = MissionKey.generate(), MissionKey.generate()
        receiver = lockstep._Channel(a, "t", ours)
        receiver.subscribe("up/*", lockstep._up_key)
        bad, good = lockstep._Channel(b, "t", theirs), lockstep._Channel(b, "t", ours)
        for _ in range(100):  # until the subscription has reached the other session (as a worker's hello does)
            bad.put("up/1", {"kind": "hello", "proc": 1})
            good.put("up/2", {"kind": "hello", "proc": 2})
            with receiver.inbox.cond:
                if receiver.inbox.cond.wait_for(lambda: ("hello", 2) in receiver.inbox.items, 0.1):
                    break
        assert ("hello", 2) in receiver.inbox.items
        for _ in range(100):  # the subscription may have arrived between the two puts: once more under the wrong key
            if receiver.auth.counters.wrong_key >= 1:
                break
            bad.put("up/1", {"kind": "hello", "proc": 1})
            time.sleep(0.05)
        assert ("hello", 1) not in receiver.inbox.items and receiver.auth.counters.wrong_key >= 1
        receiver.close()


def test_a_worker_number_below_one_is_a_usage_error(tmp_path):
    key_file = MissionKey.generate().write(tmp_path / "k")
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "worker", "--connect", "tcp/127.0.0.1:9", "--run",
                           "x", "--proc", "0", "--key-file", str(key_file)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--proc" in proc.stderr and "Traceback" not in proc.stderr
