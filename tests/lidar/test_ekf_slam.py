"""EKF-SLAM with line landmarks (Algorithm 4): consistency (NEES), a loop that closes, association.

The synthetic observer (world.lidar_truth.observe_segments) sees every wall segment at 0.3-2 m perpendicular
distance and reports the part of it within range, so walls come into and go out of view as the robot moves.
The χ² bounds use the Wilson-Hilferty approximation (scipy is not a dependency). The NEES experiment is
benchmarks/lidar_nees.mean_nees (one home), which also prints the numbers docs/lidar.md quotes.
"""

import math

import numpy as np
import pytest

from benchmarks.lidar_nees import mean_nees
from lidar_app.ekf_slam import DISSERTATION, Association, EkfParams, EkfSlam, Observation, UpdateMode, motion, wrap
from world.diff_drive import OdometryNoise, arc
from world.lidar_truth import chi2_bounds, observe_segments

# a square ring corridor: outer walls 0..6 (facing in), inner block 2..4 (facing out)
RING = [((0, 0), (0, 6)), ((0, 6), (6, 6)), ((6, 6), (6, 0)), ((6, 0), (0, 0)),
        ((2, 2), (4, 2)), ((4, 2), (4, 4)), ((4, 4), (2, 4)), ((2, 4), (2, 2))]


def observe(segments, pose, rng, sigma_r, sigma_phi, max_range=2.0, two_sided=True):
    return [Observation(*o) for o in observe_segments(segments, pose, rng, sigma_r, sigma_phi, max_range, two_sided)]


def _pose_error(truth, ekf):
    e = np.array(truth) - ekf.mu[:3]
    e[2] = wrap(e[2])
    return e


def test_default_ekf_nees_within_95_percent_bounds_over_50_runs():
    """The default filter (sequential update) on a known 1 m circle, 50 Monte-Carlo runs: the mean pose NEES over
    the runs lies inside the two-sided 95 % bounds of chi2(150)/50, overall and at (nearly) every step."""
    assert EkfParams().update is UpdateMode.SEQUENTIAL
    runs = 50
    lo, hi = chi2_bounds(3 * runs)
    m, walls = mean_nees(EkfParams(), runs)
    inside = ((m >= lo / runs) & (m <= hi / runs)).mean()
    assert inside >= 0.9, (inside, m.mean())
    assert lo / runs <= m.mean() <= hi / runs
    assert sum(n != 5 for n in walls) <= 2  # every wall once, in (nearly) every run


def test_dissertation_summed_update_of_algorithm_4_is_overconfident():
    """Lines 18-19 add gains computed from the same prior: with several walls per scan sharing the pose error,
    the filter believes more than it knows. Measured here so the docs' number is checked."""
    assert DISSERTATION.update is UpdateMode.SUMMED
    runs = 50
    _, hi = chi2_bounds(3 * runs)
    m, _ = mean_nees(DISSERTATION, runs, steps=100)
    assert m.mean() > hi / runs


def test_prediction_handles_omega_zero_and_matches_the_world():
    pose = np.array([1.0, 2.0, 0.4])
    for w in (0.0, 1e-12, 0.3, -0.7):
        delta, g, vj = motion(pose, 0.2, w, 0.5)
        assert np.all(np.isfinite(delta)) and np.all(np.isfinite(g)) and np.all(np.isfinite(vj))
        assert pose[:3] + delta == pytest.approx(np.array(arc(tuple(pose), 0.2, w, 0.5)), abs=1e-9)
        # G is the numerical Jacobian of the motion in the heading
        eps = 1e-6
        d2, _, _ = motion(pose + [0, 0, eps], 0.2, w, 0.5)
        assert ((d2 - delta) / eps)[:2] == pytest.approx(g[:2, 2], abs=1e-5)


def test_loop_closes():
    noise = OdometryNoise(v_frac=0.08, w_frac=0.08, w_per_v=0.15)
    rng = np.random.default_rng(3)
    truth = (1.0, 1.0, 0.0)
    ekf = EkfSlam(truth, EkfParams(sigma_r_m=0.01, sigma_phi_rad=0.01),
                  noise.sigmas)
    dead = EkfSlam(truth, EkfParams(), noise.sigmas)  # the same odometry, never corrected
    trace, errors = [], []
    dt = 0.1
    for lap_leg in range(5):  # four corridor legs and the start of a second lap
        for t in range(200 if lap_leg < 4 else 40):  # 4 m at 0.2 m/s, corner to corner
            truth_next = arc(truth, 0.2, 0.0, dt)
            sv, sw = noise.sigmas(0.2, 0.0)
            v_odo, w_odo = 0.2 + rng.normal(0, sv), rng.normal(0, sw)
            ekf.predict(v_odo, w_odo, dt)
            dead.predict(v_odo, w_odo, dt)
            truth = truth_next
            if t % 2 == 0:
                ekf.observe(observe(RING, truth, rng, 0.01, 0.01, two_sided=False))
            trace.append(np.trace(ekf.sigma[:2, :2]))
            errors.append(np.linalg.norm(_pose_error(truth, ekf)[:2]))
        for _ in range(10):  # a quarter turn on the spot at the corner
            sv, sw = noise.sigmas(0.0, math.pi / 2)
            w_odo = math.pi / 2 + rng.normal(0, sw)
            truth = arc(truth, 0.0, math.pi / 2, dt)
            ekf.predict(0.0, w_odo, dt)
            dead.predict(0.0, w_odo, dt)
    # Uncertainty peaks on the far side and falls once the first walls are seen again.
    peak = int(np.argmax(trace))
    assert 300 < peak < 800
    assert trace[-1] < 0.25 * max(trace)
    final = np.linalg.norm(_pose_error(truth, ekf)[:2])
    dead_final = np.linalg.norm(_pose_error(truth, dead)[:2])
    assert final < 0.05
    assert final < dead_final / 3
    assert ekf.n_walls == 8  # the eight faces, each once


def test_wall_seen_twice_in_parts_is_one_wall_with_extended_endpoints():
    ekf = EkfSlam((1.0, 1.0, 0.0))
    # the wall y = 2 seen from (1, 1): first x in [0.5, 1.5], later x in [1.3, 2.6], then x in [2.65, 3]
    first = Observation(1.0, math.pi / 2, (-0.5, 1.0), (0.5, 1.0))
    assert ekf.observe([first]) == [0]
    second = Observation(1.0, math.pi / 2, (0.3, 1.0), (1.6, 1.0))
    assert ekf.observe([second]) == [0]
    third = Observation(1.0, math.pi / 2, (1.65, 1.0), (2.0, 1.0))  # 5 cm beyond the known end
    assert ekf.observe([third]) == [0]
    assert ekf.n_walls == 1
    (x0, y0), (x1, y1) = ekf.wall_endpoints(0)
    assert sorted((x0, x1)) == pytest.approx([0.5, 3.0], abs=1e-6)
    assert y0 == pytest.approx(2.0) and y1 == pytest.approx(2.0)
    # the literal reading of section 6.6 (paired endpoint distances) makes the second view a new wall
    literal = EkfSlam((1.0, 1.0, 0.0), EkfParams(association=Association.ENDPOINT_PAIRS))
    assert literal.observe([first]) == [0]
    assert literal.observe([second]) == [1]


def test_corner_and_far_face_are_not_the_same_wall():
    ekf = EkfSlam((1.0, 1.0, 0.0))
    # wall x = 2 for y in [1, 2] and wall y = 2 for x in [1, 2]: they share the corner (2, 2)
    east = Observation(1.0, 0.0, (1.0, 0.0), (1.0, 1.0))
    north = Observation(1.0, math.pi / 2, (0.0, 1.0), (1.0, 1.0))
    assert ekf.observe([east, north]) == [0, 1]
    # the far face of that wall cell, x = 2.25, seen from x = 3 later: a different wall
    ekf.mu[0] = 3.0  # move the estimate (and pretend the truth went along)
    east_face = Observation(0.75, math.pi, (-0.75, 0.0), (-0.75, -1.0))
    assert ekf.observe([east_face]) == [2]
    assert ekf.wall(2)[0] * math.cos(ekf.wall(2)[1]) == pytest.approx(2.25)


def test_mahalanobis_gate_drops_outliers_instead_of_adding_walls():
    params = EkfParams(gate_chi2=9.21)
    ekf = EkfSlam((1.0, 1.0, 0.0), params, pose_cov=np.diag([1e-4, 1e-4, 1e-4]))
    ekf.observe([Observation(1.0, math.pi / 2, (-0.5, 1.0), (0.5, 1.0))])
    # 9 cm off: within the endpoint threshold, far outside 3 sigma of sigma_r = 2 cm
    assert ekf.observe([Observation(1.09, math.pi / 2, (-0.5, 1.09), (0.5, 1.09))]) == [None]
    assert ekf.n_walls == 1 and ekf.counters.gated_out == 1
    plain = EkfSlam((1.0, 1.0, 0.0), EkfParams(), pose_cov=np.diag([1e-4, 1e-4, 1e-4]))
    plain.observe([Observation(1.0, math.pi / 2, (-0.5, 1.0), (0.5, 1.0))])
    assert plain.observe([Observation(1.09, math.pi / 2, (-0.5, 1.09), (0.5, 1.09))]) == [0]
