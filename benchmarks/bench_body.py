"""Body speed: host time of one `Body.update` tick (it runs 37 500 times per robot per five-minute run).

The reference is the 8 ms motion tick the body has to keep up with; the ratio is how many times faster than real
time one robot's body runs on this host.
"""

from __future__ import annotations

import json
import time

import numpy as np

from motions import default_motion_path
from world.arena import load_arena
from world.body import Body
from world.gait import StepDetector, reference_trajectory

TICK_US = 8000


def _walk() -> list[tuple[int, ...]]:
    motion = json.loads(default_motion_path().read_text(encoding="utf-8"))
    return [tuple(j) for j in reference_trajectory(motion, motion["commands"]["forward"], 40)]


def _per_tick_us(fn, trajectory: list[tuple[int, ...]], repeats: int = 5) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        t = 0
        for joints in trajectory:
            t += TICK_US
            fn(t, joints)
        best = min(best, (time.perf_counter() - start) / len(trajectory))
    return best * 1e6


def run() -> list[dict]:
    trajectory = _walk()
    arena = load_arena("arena1")
    x, y, _ = arena.start_pose()

    body = Body("b", arena, (x, y, 0.0), np.random.default_rng(1))
    others = [(0.5, 0.5)]

    def body_tick(t: int, joints: tuple[int, ...]) -> None:
        body.update(t, joints, others)

    def sensors(t: int, joints: tuple[int, ...]) -> None:
        body.camera_pose()
        body.accel_g()

    detector = StepDetector()
    rows = []
    for name, fn in (("body.update per tick (walking)", body_tick), ("gait.StepDetector.feed per tick", detector.feed),
                     ("body.camera_pose + accel_g per call", sensors)):
        us = _per_tick_us(fn, trajectory)
        rows.append({"name": name, "value": round(us, 2), "unit": "us", "reference": TICK_US,
                     "ratio": round(TICK_US / us, 1)})
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
