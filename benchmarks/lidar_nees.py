"""`python -m benchmarks.lidar_nees` — EKF-SLAM consistency: mean pose NEES over Monte-Carlo runs on a known path.

The robot drives a 1 m circle (0.2 m/s, 0.2 rad/s, 100 ms steps) in a 4 x 3 m room with one free-standing wall,
with world.diff_drive's odometry noise, and sees the walls through world.lidar_truth.observe_segments (noise equal
to the filter's Q). Pose NEES (3 dof) averaged over the runs is compared at every step with the two-sided 95 %
bounds of χ²(3·runs)/runs (Wilson-Hilferty approximation; scipy is not a dependency). docs/lidar.md quotes it;
tests/lidar/test_ekf_slam.py runs the same experiment and asserts on it.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from lidar_app.ekf_slam import DISSERTATION, EkfParams, EkfSlam, Observation, wrap
from world.diff_drive import OdometryNoise, arc
from world.lidar_truth import chi2_bounds, observe_segments

ROOM = [((0, 0), (0, 3)), ((4, 3), (4, 0)), ((4, 0), (0, 0)), ((0, 3), (4, 3)), ((1.7, 1.5), (2.3, 1.5))]


def mean_nees(params: EkfParams, runs: int = 50, steps: int = 120, sigma: float = 0.01,
              seed: int = 16) -> tuple[np.ndarray, list[int]]:
    """(mean pose NEES at each step over the runs, walls each run ended with); `params` with its Q set to the
    observer's noise `sigma`."""
    noise = OdometryNoise()
    params = dataclasses.replace(params, sigma_r_m=sigma, sigma_phi_rad=sigma)
    nees = np.zeros((runs, steps))
    walls = []
    for k in range(runs):
        rng = np.random.default_rng([seed, k])
        truth = (2.0, 0.5, 0.0)
        ekf = EkfSlam(truth, params, noise.sigmas)
        for t in range(steps):
            truth = arc(truth, 0.2, 0.2, 0.1)
            sv, sw = noise.sigmas(0.2, 0.2)
            ekf.predict(0.2 + rng.normal(0, sv), 0.2 + rng.normal(0, sw), 0.1)
            if t % 2 == 0:
                seen = observe_segments(ROOM, truth, rng, sigma, sigma, max_range=2.5)
                ekf.observe([Observation(*o) for o in seen])
            e = np.array(truth) - ekf.mu[:3]
            e[2] = wrap(e[2])
            nees[k, t] = e @ np.linalg.solve(ekf.sigma[:3, :3], e)
        walls.append(ekf.n_walls)
    return nees.mean(axis=0), walls


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.lidar_nees", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--steps", type=int, default=120)
    args = parser.parse_args(argv)
    lo, hi = chi2_bounds(3 * args.runs)
    print(f"{args.runs} runs x {args.steps} steps; 95 % bounds of the mean NEES: [{lo / args.runs:.3f}, "
          f"{hi / args.runs:.3f}] (expected 3)")
    print("EKF (update)              mean NEES  steps inside bounds  walls (expected 5)")
    for label, params in (("default", EkfParams()), ("dissertation", DISSERTATION)):
        m, walls = mean_nees(params, args.runs, args.steps)
        inside = float(((m >= lo / args.runs) & (m <= hi / args.runs)).mean())
        name = f"{label} ({params.update.value})"
        print(f"{name:25s} {m.mean():10.3f}  {inside:19.2f}  mean {np.mean(walls):.2f}, max {max(walls)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
