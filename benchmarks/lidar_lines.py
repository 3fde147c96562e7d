"""`python -m benchmarks.lidar_lines` — precision and recall of seeded-region-growing lines on the built-in arenas.

Not a `bench_` row (it measures quality, not speed): for random free poses per arena, one noisy scan each, the
extracted segments are matched against the arena's true wall faces (world.lidar_truth: angle within 2°, offset
within 2 cm). Precision = segments that match a wall / all segments; recall = walls hit by at least P_min
noise-free rays that some segment matches / such walls. docs/lidar.md quotes its output.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from lidar_app.lines import SrgParams, extract_lines
from world.arena import load_arena
from world.lidar import Lidar, LidarConfig
from world.lidar_truth import score_segments, true_walls, visible_walls


def _world(line, pose):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return tuple((pose[0] + c * p[0] - s * p[1], pose[1] + s * p[0] + c * p[1]) for p in (line.p0, line.p1))


def measure(name: str, params: SrgParams, poses: int, seed: int, noise_frac: float) -> np.ndarray:
    arena = load_arena(name)
    lidar = Lidar(arena, LidarConfig(range_noise_frac=noise_frac))
    walls = true_walls(arena)
    rng = np.random.default_rng(seed)
    total = np.zeros(4, int)
    done = 0
    while done < poses:
        pose = (rng.uniform(0.2, arena.width_m - 0.2), rng.uniform(0.2, arena.height_m - 0.2),
                rng.uniform(-math.pi, math.pi))
        if arena.grid[arena.cell_of(pose[0], pose[1])] != 0:
            continue
        done += 1
        visible = visible_walls(arena, walls, pose, lidar.true_ranges(pose), lidar.angles, params.p_min)
        segments = [_world(line, pose) for line in extract_lines(lidar.scan(pose, rng).points(), params)]
        total += score_segments(walls, visible, segments)
    return total


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.lidar_lines", description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", type=float, default=0.005, help="range noise sigma as a fraction of range")
    parser.add_argument("--p-min", type=int, default=SrgParams().p_min)
    parser.add_argument("--l-min", type=float, default=SrgParams().l_min_m)
    args = parser.parse_args(argv)
    params = SrgParams(p_min=args.p_min, l_min_m=args.l_min)
    print(f"eps {params.epsilon_m} m, delta {params.delta_m} m, S_num {params.s_num}, P_min {params.p_min}, "
          f"L_min {params.l_min_m} m, noise {args.noise * 100:g} %, {args.poses} poses per arena")
    print("arena    segments  correct  precision   walls  found  recall")
    for name in ("arena1", "arena2", "arena3"):
        correct, segs, found, vis = measure(name, params, args.poses, args.seed, args.noise)
        print(f"{name:8s} {segs:8d} {correct:8d} {correct / max(segs, 1):10.3f} {vis:7d} {found:6d} "
              f"{found / max(vis, 1):7.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
