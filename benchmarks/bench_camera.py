"""Camera pipeline: host time of one `world.render.render` and one `Vision.process`, per frame.

Every frame of a paper-profile mission goes through both (15 frames/s per robot), so they set the host cost of
those runs (issue 17). The frames are mission-like: a noisy, motion-blurred, slightly rolled view with another
robot painted in, from poses along a path through arena1 and a generated arena. References measured in the same
run: the 66.7 ms frame period at 15 frames/s (the physical one), a plain copy of a frame (the floor of anything
that makes a frame) and the renderer's random draws alone (speckle and sensor noise: the part of a frame that has
to stay as it is for frames to stay the same). Each figure is the best of several passes over the frames, in
CPU time of this process (the development host is shared: wall time says more about the other work on it).
"""

from __future__ import annotations

import math
import time

import numpy as np

from phone_app.app import PhoneConfig
from phone_app.vision import Vision
from world.arena import load_arena
from world.arena_gen import generate
from world.render import DEFAULT_CAMERA, ROBOT_COLOURS_BGR, render

FRAME_PERIOD_MS = PhoneConfig.frame_period_us / 1000  # the default: the camera offers 15 frames/s
POSES_PER_ARENA = 30
PASSES = 5


def _scenes() -> list[tuple]:
    """(arena, camera pose, painted robots, blur) along a walk through each arena, turning as it goes."""
    cam = DEFAULT_CAMERA
    scenes = []
    for arena in (load_arena("arena1"), generate(3)):
        x0, y0, th0 = arena.start_pose()
        for k in range(POSES_PER_ARENA):
            th = th0 + math.radians(12 * k)
            x, y = x0 + 0.03 * k * math.cos(th0), y0 + 0.03 * k * math.sin(th0)
            sway = 0.02 * math.sin(k)
            other = (x + 0.8 * math.cos(th + 0.2), y + 0.8 * math.sin(th + 0.2), ROBOT_COLOURS_BGR[1])
            scenes.append((arena, (x, y, cam.mount_height_m, th, cam.pitch_rad + sway, 0.5 * sway), [other],
                           0.1 * (k % 4)))
    return scenes


def _best_ms(fn, items: list) -> float:
    best = float("inf")
    for _ in range(PASSES):
        start = time.process_time()
        for item in items:
            fn(item)
        best = min(best, (time.process_time() - start) / len(items))
    return best * 1000


def run() -> list[dict]:
    scenes = _scenes()
    rng = np.random.default_rng(0)
    frames = [render(a, pose, robots, rng, blur=blur) for a, pose, robots, blur in scenes]
    vision = Vision(DEFAULT_CAMERA)

    render_ms = _best_ms(lambda s: render(s[0], s[1], s[2], rng, blur=s[3]), scenes)
    clean_ms = _best_ms(lambda s: render(s[0], s[1], s[2], None), scenes)
    vision_ms = _best_ms(vision.process, frames)
    copy_ms = _best_ms(np.copy, frames)
    shape = frames[0].shape

    def draws(_frame: np.ndarray) -> None:
        rng.standard_normal((shape[0], shape[1], 1), dtype=np.float32)
        rng.standard_normal(shape, dtype=np.float32)

    draws_ms = _best_ms(draws, frames)
    rows = []
    for name, ms in (("render per frame (noise, blur, roll, 1 robot)", render_ms),
                     ("render per frame, noise-free", clean_ms), ("vision.process per frame", vision_ms),
                     ("render's random draws alone (floor)", draws_ms), ("copy of a frame (floor)", copy_ms)):
        rows.append({"name": f"camera: {name}", "value": round(ms, 4), "unit": "ms",
                     "reference": round(FRAME_PERIOD_MS, 1), "ratio": ms / FRAME_PERIOD_MS})
    for name, ms in (("render", render_ms), ("vision.process", vision_ms)):
        rows.append({"name": f"camera: {name} / copy of a frame", "value": round(ms, 4), "unit": "ms",
                     "reference": round(copy_ms, 4), "ratio": ms / copy_ms})
    rows.append({"name": "camera: render / its random draws", "value": round(render_ms, 4), "unit": "ms",
                 "reference": round(draws_ms, 4), "ratio": render_ms / draws_ms})
    return rows


if __name__ == "__main__":
    from benchmarks.__main__ import format_table

    print(format_table(run()))
