"""Integer particle filter vs float references; the paper's weight update and resampling; dead reckoning."""

import math

import numpy as np
import pytest

from phone_app.fixedpoint import bau_from_deg, rad_from_bau
from phone_app.localization import WEIGHT_TOTAL, DeadReckoning, FilterParams, ParticleFilter, Sighting
from phone_app.recency_map import RecencyMap
from phone_app.vision import Detection, VisionResult
from world.body import NoiseProfile


def float_step(x, y, th, fwd, left, turn):
    th += turn / 2
    x += fwd * math.cos(th) - left * math.sin(th)
    y += fwd * math.sin(th) + left * math.cos(th)
    return x, y, th + turn / 2


@pytest.mark.parametrize("kind,fwd,left,turn_deg", [("forward", 50, 0, 0), ("back", -50, 0, 0),
                                                    ("side_left", 0, 30, 0), ("side_right", 0, -30, 0),
                                                    ("turn_left", 0, 0, 15), ("crawl", 20, 0, 0)])
def test_dead_reckoning_matches_float_within_2mm_per_10_steps(kind, fwd, left, turn_deg):
    start = (1000, 1200, bau_from_deg(37))
    dr = DeadReckoning(start)
    x, y, th = 1000.0, 1200.0, math.radians(37)
    for _ in range(10):
        dr.predict(kind, 1)
        x, y, th = float_step(x, y, th, fwd, left, math.radians(turn_deg))
    ex, ey, et = dr.estimate()
    assert abs(ex - x) <= 2 + 10 and abs(ey - y) <= 2 + 10  # 1 mm truncation per step + table error
    assert abs(math.remainder(rad_from_bau(et) - th, math.tau)) < math.radians(0.2)


def test_predict_mean_and_spread_match_float_reference():
    pf = ParticleFilter(2000, (2000, 2000, 0), seed=3, start_sd_mm=0, start_sd_bau=0)
    pf.predict("forward", 10)
    # float reference: 10 steps of the body's N(50, 15) with heading drift N(0, 3 deg) per step
    body = NoiseProfile()
    sd_mm = 1000 * body.step_sigma_frac * body.step_m
    assert sd_mm == pytest.approx(15)
    rng = np.random.default_rng(0)
    xs = []
    for _ in range(4000):
        x = y = th = 0.0
        for _ in range(10):
            x, y, th = float_step(x, y, th, rng.normal(50, sd_mm), 0.0, rng.normal(0, math.radians(3)))
        xs.append((x, y))
    ref = np.array(xs)
    assert abs((pf.x - 2000).mean() - ref[:, 0].mean()) < 8
    assert abs((pf.x - 2000).std() - ref[:, 0].std()) < 8
    assert abs((pf.y - 2000).std() - ref[:, 1].std()) < 8
    assert pf.x.dtype == np.int64 and pf.th.dtype == np.int64


def test_turn_noise_sd_is_4_degrees():
    pf = ParticleFilter(3000, (2000, 2000, 0), seed=4, start_sd_mm=0, start_sd_bau=0)
    pf.predict("turn_left", 1)
    th = np.array([rad_from_bau(int(t)) for t in pf.th])
    assert abs(np.degrees(th.mean()) - 15) < 0.5
    assert abs(np.degrees(th.std()) - 4) < 0.4


def test_same_seed_same_particles():
    a = ParticleFilter(100, (1000, 1000, 0), seed=9)
    b = ParticleFilter(100, (1000, 1000, 0), seed=9)
    for pf in (a, b):
        pf.predict("forward", 3)
        pf.predict("turn_right", 2)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.th, b.th)


def wall_map():
    m = RecencyMap(16, 16, 250)
    m.grid[2:14, 8] = 128  # a wall column at x in [2000, 2250]
    return m


def test_update_favours_particles_consistent_with_the_map():
    m = wall_map()
    pf = ParticleFilter(2, (0, 0, 0), seed=1, start_sd_mm=0, start_sd_bau=0)
    pf.x[:] = [1000, 1500]
    pf.y[:] = [2000, 2000]
    pf.th[:] = 0
    pf.params = FilterParams(resampler="systematic")  # keep weights visible: N_eff gate
    res = VisionResult(detections=[Detection(1000, 0, "wall", 200)])  # truth: particle 0
    pf.update(res, m)
    assert pf.w[0] > pf.w[1]
    assert int(pf.w.sum()) <= WEIGHT_TOTAL


def float_match(d_mm, range_mm, p):
    sigma = p.sigma_mm + range_mm * p.sigma_permille / 1024
    return 256 * math.exp(-(d_mm ** 2) / (2 * sigma ** 2))


def five_particles(weighting):
    pf = ParticleFilter(5, (0, 0, 0), seed=2, start_sd_mm=0, start_sd_bau=0,
                        params=FilterParams(resampler="systematic", use_border=False, weighting=weighting,
                                            temper_q8=64))  # the paper amount, as in the paper profile
    pf.x[:] = [1000, 1040, 960, 1100, 700]
    pf.y[:] = 2000
    pf.th[:] = 0
    pf.w[:] = [100000, 300000, 200000, 250000, 198576]
    return pf


# contact points at x + 1000: 2000 (on the wall face), 2040 (inside: 0), 1960 (40 mm short), 2100 (inside),
# 1700 (300 mm short: beyond the 3x3 search, counted as one cell = 250 mm)
CONTACT_MISS_MM = [0, 0, 40, 0, 250]


def test_paper_weight_update_matches_float_reference_within_1_percent():
    pf = five_particles("paper")
    p = pf.params
    w0 = pf.w.astype(float)
    cert = 180
    pf.update(VisionResult(detections=[Detection(1000, 0, "wall", cert)] * 3), wall_map())
    g = np.array([float_match(d, 1000, p) for d in CONTACT_MISS_MM])
    lik = (p.floor_q8 + g * (256 - p.floor_q8) / 256) / 256
    log_w = 3 * np.log2(lik) * cert / 256 * p.temper_q8 / 256
    ref = w0 * 2 ** (log_w - log_w.max())
    ref = ref / ref.sum() * WEIGHT_TOTAL
    assert np.allclose(pf.w, ref, rtol=1e-2)


def test_additive_weight_update_matches_float_reference_within_1_percent():
    pf = five_particles("additive")
    p = pf.params
    w0 = pf.w.astype(float)
    cert = 180
    pf.update(VisionResult(detections=[Detection(1000, 0, "wall", cert)]), wall_map())
    g = np.array([float_match(d, 1000, p) for d in CONTACT_MISS_MM])
    mean = WEIGHT_TOTAL / 5
    ref = w0 * (256 - p.decay_q8) / 256 + (g * cert / 256) * mean * p.gain_q8 / 65536
    ref = ref / ref.sum() * WEIGHT_TOTAL
    assert np.allclose(pf.w, ref, rtol=1e-2)


def test_select_with_replacement_concentrates_on_heavy_particles():
    pf = ParticleFilter(100, (1000, 1000, 0), seed=5)
    pf.w[:] = 1
    pf.w[7] = WEIGHT_TOTAL
    pf.x[7] = 4242
    pf._resample_if_needed()
    assert (pf.x == 4242).sum() >= 98
    assert int(pf.w.sum()) == (WEIGHT_TOTAL // 100) * 100


def test_systematic_resampler_is_neff_gated():
    pf = ParticleFilter(100, (1000, 1000, 0), seed=5, params=FilterParams(resampler="systematic"))
    before = pf.x.copy()
    assert pf.neff() == 100
    pf._resample_if_needed()
    assert np.array_equal(pf.x, before)
    pf.w[:] = 1
    pf.w[3] = WEIGHT_TOTAL
    assert pf.neff() < 50
    pf._resample_if_needed()
    assert (pf.x == before[3]).all()


def test_weighted_mean_and_cluster_estimates():
    pf = ParticleFilter(10, (0, 0, 0), seed=1, start_sd_mm=0, start_sd_bau=0)
    pf.x[:] = [1000] * 6 + [3000] * 4
    pf.y[:] = 500
    pf.th[:] = [bau_from_deg(350)] * 3 + [bau_from_deg(10)] * 3 + [bau_from_deg(90)] * 4
    x, y, th = pf.estimate()
    assert x == 1800 and y == 500
    pf.params = FilterParams(estimator="cluster")
    x, y, th = pf.estimate()
    assert x == 1000 and y == 500 and abs(((th + 32768) & 0xFFFF) - 32768) < 30


def test_border_contact_localises():
    m = RecencyMap(16, 16, 250)
    pf = ParticleFilter(2, (0, 0, 0), seed=1, start_sd_mm=0, start_sd_bau=0,
                        params=FilterParams(resampler="systematic"))
    pf.x[:] = [2000, 2000]
    pf.y[:] = [1000, 1400]
    pf.th[:] = bau_from_deg(-90)
    pf.update(VisionResult(border_rays=[(0, 1000, 200)]), m)  # south border 1 m ahead: particle 0
    assert pf.w[0] * 100 > 120 * pf.w[1]  # tempered: one contact moves weight ~25 %


def test_free_ray_through_a_mapped_landmark_is_penalised():
    m = wall_map()
    pf = ParticleFilter(2, (0, 0, 0), seed=1, start_sd_mm=0, start_sd_bau=0,
                        params=FilterParams(resampler="systematic"))
    pf.x[:] = [1000, 1000]
    pf.y[:] = 2000
    pf.th[:] = [bau_from_deg(180), 0]  # particle 1 would look through the wall
    pf.update(VisionResult(free_rays=[(0, 2000)], detections=[Detection(900, bau_from_deg(90), "robot", 99)]), m)
    assert pf.w[0] > pf.w[1]


def test_random_particle_recovery_injects_when_evidence_collapses():
    pf = ParticleFilter(100, (1000, 1000, 0), seed=1, params=FilterParams(recovery_permille=100))
    m = wall_map()
    good = VisionResult(detections=[Detection(1000 - 1000 + 1000, 0, "wall", 250)])
    pf.x[:] = 900
    pf.y[:] = 2000
    pf.th[:] = 0
    for _ in range(30):
        pf.update(good, m)
    assert pf.recovered == 0
    bad = VisionResult(detections=[Detection(300, 0, "wall", 250)])
    for _ in range(10):
        pf.update(bad, m)
    assert pf.recovered > 0


def test_bad_arguments_are_clear_errors():
    with pytest.raises(ValueError, match="particle"):
        ParticleFilter(0, (0, 0, 0), seed=1)
    pf = ParticleFilter(10, (0, 0, 0), seed=1)
    with pytest.raises(ValueError, match="kind"):
        pf.predict("fly", 1)
    with pytest.raises(ValueError, match="steps"):
        pf.predict("forward", -1)
    with pytest.raises(ValueError, match="resampler"):
        ParticleFilter(10, (0, 0, 0), seed=1, params=FilterParams(resampler="magic"))


def test_resize_for_budget_degradation():
    pf = ParticleFilter(100, (1000, 1000, 0), seed=1)
    pf.resize(50)
    assert pf.n == 50 and pf.x.shape == (50,) and int(pf.w.sum()) == (WEIGHT_TOTAL // 50) * 50
    pf.predict("forward", 1)
    pf.resize(120)
    pf.predict("forward", 1)
    assert pf.x.shape == (120,)


def test_filter_keeps_a_dead_reckoning_track():
    pf = ParticleFilter(20, (1000, 1000, 0), seed=1)
    pf.predict("forward", 4)
    pf.predict("turn_left", 6)
    pf.predict("forward", 2)
    dr = DeadReckoning((1000, 1000, 0))
    dr.predict("forward", 4)
    dr.predict("turn_left", 6)
    dr.predict("forward", 2)
    assert pf.dead_reckoning() == dr.estimate()


def test_spread_and_confidence_for_map_gating():
    pf = ParticleFilter(400, (2000, 2000, 0), seed=3, start_sd_mm=0, start_sd_bau=0)
    assert pf.spread_mm() == 0 and pf.heading_spread_bau() < 40 and pf.confident()
    pf.predict("forward", 6)  # heading drift sd 3 deg/step -> ~7 deg after 6 steps
    assert 20 < pf.spread_mm() < 120
    spread_deg = pf.heading_spread_bau() * 360 / 65536
    th = np.array([rad_from_bau(int(t)) for t in pf.th])
    assert abs(spread_deg - np.degrees(th.std())) < 1.0
    assert not pf.confident(max_heading_bau=bau_from_deg(3))


def test_cell_agreement_is_the_weighted_share_of_particles_that_agree_on_the_cell():
    m = RecencyMap(16, 16, 250)
    pf = ParticleFilter(4, (0, 0, 0), seed=1, start_sd_mm=0, start_sd_bau=0)
    pf.x[:] = [1000, 1000, 1000, 1000]
    pf.y[:] = [1125, 1125, 1125, 1125]  # the middle of a cell row
    pf.th[:] = 0
    ahead = Detection(1000, 0, "wall", 200)  # contact at x = 2000: a cell edge, the cell beyond is col 8
    assert pf.cell_agreement_q8([ahead], m).tolist() == [256]
    pf.y[:] = [1125, 1125, 1240, 1260]  # two particles across the row boundary at y = 1250
    pf.w[:] = [WEIGHT_TOTAL // 4] * 4
    share = pf.cell_agreement_q8([ahead], m)[0]
    assert 180 <= share <= 200  # three of four agree with the estimate's cell (mean y ~1187)
    pf.w[:] = [WEIGHT_TOTAL // 8, WEIGHT_TOTAL // 8, WEIGHT_TOTAL // 8, WEIGHT_TOTAL * 5 // 8]
    assert pf.cell_agreement_q8([ahead], m)[0] < 128  # the heavy particle is across the edge from the mean


def test_app_maps_only_the_detections_the_cloud_agrees_on():
    from phone_app.app import PhoneApp, PhoneConfig

    cfg = PhoneConfig(robot_id=0, name="Rogue", rows=16, cols=16, cell_mm=250, start_pose=(1000, 1125, 0),
                      commands={}, particles=4, map_min_agreement_q8=200)
    app = PhoneApp(cfg, link=None, radio=None, vision=None)
    pf = app.pf
    pf.x[:] = 1000
    pf.y[:] = [1125, 1125, 1240, 1260]
    pf.th[:] = 0
    pf.w[:] = [WEIGHT_TOTAL // 4] * 4
    sure = Detection(1000, bau_from_deg(10), "wall", 200)  # lands in row y 1250..1500 for every particle
    unsure = Detection(1000, 0, "wall", 200)
    robot = Detection(800, 0, "robot", 200, hue=10)
    res = app._agreed(VisionResult(detections=[sure, unsure, robot], free_rays=[(100, 2000)]))
    assert res.detections == [sure, robot]
    assert res.free_rays[0] == (100, 2000)
    assert res.free_rays[1][0] == 0 and 800 < res.free_rays[1][1] < 1000  # the floor up to it was seen empty
    assert app.stats.detections_not_mapped == 1
    app.cfg.map_min_agreement_q8 = 0
    assert app._agreed(VisionResult(detections=[sure, unsure])).detections == [sure, unsure]


@pytest.mark.parametrize("truth_permille", [900, 1080])
def test_step_calibration_learns_a_robot_whose_steps_are_short_or_long(truth_permille):
    """Evidence that keeps pulling the estimate back (or on) along each walk is a step-length bias: the scale
    follows it, so later walks are predicted at the robot's own step length; switched off, it stays 1."""
    import dataclasses

    for on in (True, False):
        pf = ParticleFilter(100, (2000, 2000, 0), seed=4, params=dataclasses.replace(FilterParams(),
                                                                                      step_calibration=on))
        for _ in range(150):
            x0 = int(pf.estimate()[0])
            pf.predict("forward", 4)
            walked = int(pf.estimate()[0]) - x0
            pf.x = pf.x - walked + 4 * 50 * truth_permille // 1000  # where a face or a landmark shows it went
            pf.th = pf.th * 0  # keep walking east
        if on:
            assert abs(pf.step_scale_q10 - 1024 * truth_permille // 1000) <= 25
        else:
            assert pf.step_scale_q10 == 1024


def _random_cloud(rng, n, spread_mm, centre_mm):
    x = rng.integers(centre_mm - spread_mm, centre_mm + spread_mm + 1, n).astype(np.int64)
    y = rng.integers(centre_mm - spread_mm, centre_mm + spread_mm + 1, n).astype(np.int64)
    th = rng.integers(-200_000, 200_000, n).astype(np.int64)  # headings unwrapped, as the filter lets them run
    return x, y, th


def test_free_ray_crossings_are_the_general_box_form():
    """The flat, padded, int32 count of free-ray points on mapped cells against the (n, R, K) definition: random
    grids, clouds on and far off the grid, rays shorter than a step, of zero and of negative range."""
    from phone_app.localization import _free_ray_crossings, _free_ray_crossings_general

    rng = np.random.default_rng(7)
    taken = 0
    for trial in range(300):
        rows, cols = int(rng.integers(1, 30)), int(rng.integers(1, 30))
        cell = int(rng.choice([1, 7, 100, 250, 333]))
        step = int(rng.choice([1, 50, 125, 400]))
        occ = rng.random((rows, cols)) < rng.random()
        n = int(rng.integers(1, 60))
        spread = cell * int(rng.choice([0, 1, 5, 40, 200]))  # 200 cells: often past the pad, declined
        x, y, th = _random_cloud(rng, n, spread, cell * int(rng.integers(-10, 35)))
        rays = int(rng.integers(1, 20))
        reach = int(rng.choice([3000, 12 * cell]))
        fr = np.stack([rng.integers(-70_000, 70_000, rays), rng.integers(-300, reach, rays)], axis=1).astype(np.int64)
        if trial % 10 == 0:
            fr[:, 1] = rng.integers(-step, step, rays)  # no ray reaches its first point
        want_c, want_points = _free_ray_crossings_general(x, y, th, fr.copy(), occ, cell, step)
        got = _free_ray_crossings(x, y, th, fr.copy(), occ, cell, step)
        if got is None:
            continue
        taken += 1
        assert got[1] == want_points
        assert got[0].dtype == np.int64 and np.array_equal(got[0], want_c)
    assert taken > 150, taken


def test_free_ray_crossings_decline_where_the_bounds_fail():
    from phone_app.localization import _free_ray_crossings, _free_ray_crossings_general

    occ = np.ones((4, 4), dtype=bool)
    th = np.zeros(3, dtype=np.int64)
    near = np.array([100, 200, 300], dtype=np.int64)
    fr = np.array([[0, 500], [16384, 900]], dtype=np.int64)
    assert _free_ray_crossings(near, near, th, fr, occ, 100, 50) is not None
    far = np.array([100, 200, 10**12], dtype=np.int64)  # beyond int32, and a margin wider than the pad allows
    assert _free_ray_crossings(far, near, th, fr, occ, 100, 50) is None
    assert _free_ray_crossings(near, near, th, np.array([[0, 1 << 20]], dtype=np.int64), occ, 100, 50) is None
    # the filter then counts by the general form: a particle far off the grid crosses nothing
    crossings, points = _free_ray_crossings_general(far, near, th, fr, occ, 100, 50)
    assert points == 28 and crossings[2] == 0 and crossings[0] > 0


def test_box_distance_over_the_neighbourhood_at_once_is_the_neighbour_loop():
    from phone_app.localization import _box_distance2, _box_distance2_general

    rng = np.random.default_rng(11)
    for _ in range(300):
        rows, cols = int(rng.integers(1, 25)), int(rng.integers(1, 25))
        cell = int(rng.choice([1, 9, 100, 250]))
        occ = rng.random((rows, cols)) < rng.random()
        shape = (int(rng.integers(1, 50)), int(rng.integers(1, 6)))
        lo, hi = -2 * cell, (max(rows, cols) + 2) * cell
        ex = rng.integers(lo, hi, shape).astype(np.int64)
        ey = rng.integers(lo, hi, shape).astype(np.int64)
        got = _box_distance2(ex, ey, occ, cell)
        assert got.dtype == np.int64 and np.array_equal(got, _box_distance2_general(ex, ey, occ, cell))


def _sighting_cloud() -> ParticleFilter:
    """A cloud 150 mm wide around (2000, 2000) facing east, the robot truly at (2100, 1900)."""
    return ParticleFilter(300, (2000, 2000, 0), seed=3, start_sd_mm=150, start_sd_bau=0,
                          params=FilterParams(resampler="systematic"))


def test_a_teammate_sighting_pulls_the_cloud_towards_the_true_pose():
    """A teammate reported at (3100, 1900), seen dead ahead 1 m off (940 mm to its near side): the particles
    that would see it there gain weight, so the estimate moves from (2000, 2000) towards (2100, 1900): slowly, by
    design (tempered: a third of the way in six frames)."""
    truth = (2100, 1900)
    seen = Sighting(1000 - FilterParams().sighting_radius_mm, 0, 3100, 1900, 16)
    pf = _sighting_cloud()
    before = math.hypot(pf.estimate()[0] - truth[0], pf.estimate()[1] - truth[1])
    for _ in range(6):
        pf.update(VisionResult(), RecencyMap(16, 16, 250), [seen])
    after = math.hypot(pf.estimate()[0] - truth[0], pf.estimate()[1] - truth[1])
    assert before > 140 and after < before * 0.65
    untouched = _sighting_cloud()
    untouched.update(VisionResult(), RecencyMap(16, 16, 250))  # no sighting: no evidence, nothing moves
    assert untouched.estimate() == _sighting_cloud().estimate()


def test_a_sighting_is_tempered_and_an_unsure_teammate_pulls_less():
    """One sighting moves any particle's weight by at most ~2.4 x (two tempered terms at the floor), so one wrong
    sighting cannot throw the cloud; and a teammate with a wide cloud of its own (its spread in the noise) pulls
    less than a sure one."""
    ratios = {}
    for spread in (16, 400):
        pf = _sighting_cloud()
        pf.params = FilterParams(resampler="systematic")
        w0 = pf.w.copy()
        pf._resample_if_needed = lambda: 0  # look at the weights this one sighting gives, before resampling
        pf.update(VisionResult(), RecencyMap(16, 16, 250), [Sighting(940, 0, 3100, 1900, spread)])
        ratios[spread] = int(pf.w.max()) / max(1, int(pf.w.min()))
        assert (w0 == w0[0]).all()
    assert 1.5 < ratios[16] <= 2.5
    assert ratios[400] < ratios[16]


def test_a_sighting_behind_the_robot_is_a_miss_not_a_match():
    """The miss across is the chord at the bearing residual: a teammate seen straight ahead but reported straight
    behind scores no better than one a quarter turn off (d sin(residual) would call it a perfect match)."""
    pf = ParticleFilter(3, (2000, 2000, 0), seed=1, start_sd_mm=0, start_sd_bau=0)
    pf.th[:] = [0, bau_from_deg(90), bau_from_deg(180)]  # the mate at (3000, 2000): ahead, right, behind
    across, along = pf._sighting_scores([Sighting(940, 0, 3000, 2000, 0)])
    assert across[0, 0] == 256 and across[1, 0] < 8 and across[2, 0] <= across[1, 0]
    assert (along[:, 0] == along[0, 0]).all()  # the range does not depend on the heading
