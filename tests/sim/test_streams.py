"""Each subsystem draws from its own random stream: a change to the phone's timing does not change the world."""

from __future__ import annotations

import numpy as np

from sim.mission import Mission, MissionConfig
from sim.streams import SUBSYSTEMS, robot_streams
from world.arena import load_arena


def _steps(phone_mhz: float) -> dict[str, list]:
    steps: dict[str, list] = {}
    cfg = MissionConfig(arena=load_arena("arena1"), agents=2, minutes=0.75, seed=3, phone_mhz=phone_mhz,
                        deploy_interval_s=2.0, step_tap=lambda name, ev: steps.setdefault(name, []).append(ev))
    mission = Mission(cfg)
    biases = {}
    try:
        mission.run()
        biases = {r.name: r.body.step_bias for r in mission.robots}
        frames = sum(r.phone.stats.frames_processed for r in mission.robots)
    finally:
        mission.close()
    return {"steps": steps, "biases": biases, "frames": frames}


def test_a_slower_phone_leaves_the_bodies_noise_unchanged_for_the_same_commanded_steps():
    fast, slow = _steps(235.0), _steps(40.0)
    assert fast["frames"] != slow["frames"], "the phones' timing differs (fewer frames processed on the slow one)"
    assert fast["biases"] == slow["biases"], "each body's step-length bias is its own draw"
    compared = 0
    for name, fast_steps in fast["steps"].items():
        slow_steps = slow["steps"].get(name, [])
        for a, b in zip(fast_steps, slow_steps, strict=False):
            if a.kind != b.kind:
                break  # the phones commanded something different from here on
            if a.kind in ("fall", "getup"):
                continue
            # the same kind of step drew the same noise: the same turn (or heading drift) ...
            assert a.dtheta == b.dtheta, (name, compared, a, b)
            # ... and, where nothing blocked it, the same length
            if not a.collided and not b.collided:
                assert np.hypot(a.dx, a.dy) == np.hypot(b.dx, b.dy), (name, compared, a, b)
            compared += 1
    assert compared >= 10, f"only {compared} steps were commanded alike: the test compared too little"


def test_streams_are_distinct_per_robot_and_subsystem_and_fixed_by_the_seed():
    draws = {(i, s): robot_streams(7, i).generator(s).random() for i in range(3) for s in SUBSYSTEMS}
    assert len(set(draws.values())) == len(draws), "no two streams coincide"
    assert robot_streams(7, 1).generator("camera").random() == draws[(1, "camera")]
    assert robot_streams(8, 1).generator("camera").random() != draws[(1, "camera")]
    assert robot_streams(7, 2).int_seed("phone") == robot_streams(7, 2).int_seed("phone") < 2**63
