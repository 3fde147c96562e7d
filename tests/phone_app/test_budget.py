"""ARM9 cycle model and the per-frame scheduler: delays, drops while busy, degradation."""

import pytest

from phone_app.budget import DEFAULT_COST, Degrader, PhoneCpu


def test_cost_model_scales_with_work():
    c = DEFAULT_COST
    assert c.update(100, 20, 0) == 2 * c.update(50, 20, 0)
    assert c.vision(176 * 144, 4, 3, 1000, 10) > c.vision(176 * 144, 4, 3, 1000, 0)
    assert c.predict(100, 3) == 3 * c.predict(100, 1)
    assert c.map_observe(5, 100, 40) == 5 * c.map_per_detection + 100 * c.map_per_ray_cell + 40 * c.map_per_circle_test


def test_frame_delay_is_cycles_over_clock_and_busy_frames_drop():
    cpu = PhoneCpu(mhz=100, os_share_permille=0)
    assert cpu.accept_frame(0)
    ready = cpu.finish(0, {"vision": 5_000_000, "filter": 1_000_000})
    assert ready == 60_000  # 6 M cycles at 100 MHz = 60 ms
    assert not cpu.accept_frame(33_000)  # still busy
    assert cpu.accept_frame(66_000)
    m = cpu.metrics()
    assert m["frames_dropped_busy"] == 1 and m["frames_offered"] == 3
    assert m["kernels"]["vision"] == {"cycles": 5_000_000, "calls": 1}


def test_slower_clock_processes_fewer_frames():
    def run(mhz):
        cpu = PhoneCpu(mhz=mhz)
        for t in range(0, 10_000_000, 66_667):
            if cpu.accept_frame(t):
                cpu.finish(t, {"vision": 4_000_000})
        return cpu.counters.frames_processed, cpu.counters.frames_dropped_busy

    fast, slow = run(235), run(60)
    assert slow[0] < fast[0] and slow[1] > 0 and fast[1] == 0


def test_os_share_reduces_available_cycles():
    assert PhoneCpu(235, 250).duration_us(1_762_500) == 10_000
    with pytest.raises(ValueError, match="MHz"):
        PhoneCpu(0)
    with pytest.raises(ValueError, match="os_share"):
        PhoneCpu(235, 1000)


def test_degrader_drops_particles_then_vision_and_recovers():
    d = Degrader(100, 25)
    for _ in range(6):  # 100 -> 75 -> 56 -> 42 -> 31 -> 25, then vision skipping
        d.after_frame(80_000, 66_000)
    assert d.particles == 25 and d.skip_vision_every == 2
    assert [d.run_vision_now() for _ in range(4)] == [True, False, True, False]
    for _ in range(12):
        d.after_frame(10_000, 66_000)
    assert d.particles == 100 and d.skip_vision_every == 0


def test_budget_frame_cycles_and_duration():
    from phone_app.budget import Budget
    from phone_app.localization import ParticleFilter
    from phone_app.recency_map import RecencyMap
    from phone_app.vision import Detection, VisionResult

    res = VisionResult(detections=[Detection(1000, 0, "wall", 200)] * 4, free_rays=[(0, 2000)] * 3, cycles=2_000_000)
    m = RecencyMap(16, 16, 250)
    b235, b60 = Budget(235), Budget(60.0)
    small = b235.frame_cycles(res, ParticleFilter(25, (0, 0, 0), 1), m)
    big = b235.frame_cycles(res, ParticleFilter(100, (0, 0, 0), 1), m)
    assert 2_000_000 < small < big
    assert b60.us_for(big) > b235.us_for(big) * 3
    assert b235.us_for(1_762_500) == 10_000
    assert b235.totals()["vision"] == 4_000_000
    with pytest.raises(ValueError, match="MHz"):
        Budget(0)
