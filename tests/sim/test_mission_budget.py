"""A slower phone really sees less: the ARM9 budget delays results, drops frames, and degrades the app."""

from sim.mission import Mission, MissionConfig
from world.arena import load_arena


def run(mhz: float) -> dict:
    mission = Mission(MissionConfig(arena=load_arena("arena3"), agents=1, minutes=1.0, seed=6, phone_mhz=mhz))
    try:
        return mission.run()["per_robot"][0]
    finally:
        mission.close()


def test_a_slow_phone_processes_fewer_frames_and_reports_the_drops():
    fast, slow = run(235.0), run(60.0)
    assert fast["frames_processed"] > slow["frames_processed"] > 0
    assert fast["frames_dropped"] == 0 and slow["frames_dropped"] > 0
    assert slow["cycles"]["vision"] > 0 and slow["cycles"]["filter_predict"] > 0


def test_an_overloaded_phone_sheds_particles_before_vision():
    robot = run(25.0)  # a frame's work now takes longer than the camera's frame period
    assert robot["particles_final"] < 100
    assert robot["frames_processed"] > 0


def test_an_explicit_particle_count_wins_over_the_methods():
    """--particles N is the user's: the paper profile and the default method both run N; without it each runs its own
    (the paper's 100, the default method's 300)."""
    from phone_app import method

    for features, particles, want in ((frozenset(), None, 100), (method.profile("maslam"), None, 300),
                                      (frozenset(), 40, 40), (method.profile("maslam"), 40, 40)):
        mission = Mission(MissionConfig(arena=load_arena("arena1"), agents=2, minutes=0.1, seed=0, particles=particles,
                                        features=features, video_path=None))
        try:
            assert [r.phone.pf.n for r in mission.robots] == [want, want], (sorted(features), particles)
        finally:
            mission.close()


def test_a_robots_record_is_its_reported_map():
    """What a mission scores (and a robot process reports) is the phone's reported map, not its working map."""
    import numpy as np

    from phone_app import method

    features = method.resolve(with_=["confirmed-map"])
    mission = Mission(MissionConfig(arena=load_arena("arena1"), agents=1, minutes=0.5, seed=0, features=features,
                                    video_path=None))
    try:
        mission.run()
        (robot,) = mission.robots
        working = robot.phone.map.grid
        record = mission.judged()[0].record.grid
        assert np.any((working > 0) & (working < 160)), "the half-minute run should hold a landmark seen once"
        assert np.array_equal(record, np.where(working >= 160, working, 0))
    finally:
        mission.close()
