"""Phone app kernels: host time per frame and modelled ARM9 cycles, against the 235 MHz budget.

A fixed scene (arena1 from its start, looking at the nearest walls) is rendered once per pose; vision, the
filter's update and the map's observe run on each frame. Rows give host milliseconds (reference: the 66.7 ms frame
period at 15 frames/s), modelled cycles (reference: the cycles one frame period offers the app at 235 MHz after the
OS share) and the share of that budget; plus the renderer's host time, since the world renders every frame.
"""

from __future__ import annotations

import math
import time

import numpy as np

from phone_app.budget import DEFAULT_COST, PHONE_MHZ, PhoneCpu
from phone_app.fixedpoint import bau_from_rad
from phone_app.localization import ParticleFilter
from phone_app.recency_map import RecencyMap
from phone_app.vision import Vision
from world.arena import load_arena
from world.render import DEFAULT_CAMERA, render

FRAME_PERIOD_US = 66_667
FRAMES = 40


def _poses(arena) -> list[tuple[float, float, float]]:
    x0, y0, th0 = arena.start_pose()
    out = []
    for k in range(FRAMES):
        out.append((x0 + 0.02 * k, y0 + 0.05 * k, th0 + math.radians(9 * k)))
    return out


def run() -> list[dict]:
    arena = load_arena("arena1")
    vision = Vision(DEFAULT_CAMERA)
    rng = np.random.default_rng(0)
    poses = _poses(arena)
    t0 = time.perf_counter()
    frames = [render(arena, (x, y, 0.32, th, math.radians(20), 0.0), [], rng, blur=0.2) for x, y, th in poses]
    render_ms = (time.perf_counter() - t0) * 1000 / len(frames)

    cmap = RecencyMap(arena.rows, arena.cols, int(round(arena.cell_m * 1000)))
    cmap.grid[arena.occupied()] = 128  # a mapped arena: the filter and map do their full work
    pf = ParticleFilter(100, (int(poses[0][0] * 1000), int(poses[0][1] * 1000), bau_from_rad(poses[0][2])), seed=1)
    host = {"vision": 0.0, "filter": 0.0, "map": 0.0}
    cycles = {"vision": 0, "filter": 0, "map": 0}
    for frame, (x, y, th) in zip(frames, poses, strict=True):
        t = time.perf_counter()
        res = vision.process(frame)
        host["vision"] += time.perf_counter() - t
        cycles["vision"] += res.cycles
        pf.x[:] = int(x * 1000)
        pf.y[:] = int(y * 1000)
        pf.th[:] = bau_from_rad(th)
        t = time.perf_counter()
        cycles["filter"] += pf.predict("forward", 1) + pf.update(res, cmap)
        host["filter"] += time.perf_counter() - t
        t = time.perf_counter()
        cycles["map"] += cmap.observe(pf.estimate(), res)
        host["map"] += time.perf_counter() - t

    n = len(frames)
    cpu = PhoneCpu()
    budget_cycles = cpu.app_cycles_per_s * FRAME_PERIOD_US // 1_000_000
    period_ms = FRAME_PERIOD_US / 1000
    rows = [{"name": "render frame (host)", "value": render_ms, "unit": "ms", "reference": period_ms,
             "ratio": render_ms / period_ms}]
    total_cycles = 0
    for k in ("vision", "filter", "map"):
        ms = host[k] * 1000 / n
        cyc = cycles[k] // n
        total_cycles += cyc
        rows.append({"name": f"{k} per frame (host)", "value": ms, "unit": "ms", "reference": period_ms,
                     "ratio": ms / period_ms})
        rows.append({"name": f"{k} per frame (ARM9 model)", "value": cyc / 1e6, "unit": "Mcycles",
                     "reference": budget_cycles / 1e6, "ratio": cyc / budget_cycles})
    rows.append({"name": "phone frame total (ARM9 model, 235 MHz)", "value": total_cycles / 1e6, "unit": "Mcycles",
                 "reference": budget_cycles / 1e6, "ratio": total_cycles / budget_cycles})
    for mhz in (PHONE_MHZ, 60):
        c = PhoneCpu(mhz)
        ms = c.duration_us(total_cycles) / 1000
        rows.append({"name": f"phone frame latency at {mhz} MHz (model)", "value": ms, "unit": "ms",
                     "reference": period_ms, "ratio": ms / period_ms})
    rows.append({"name": "vision cycles per pixel (model)", "value": cycles["vision"] / n / (176 * 144),
                 "unit": "cycles/px", "reference": DEFAULT_COST.capture_per_px + DEFAULT_COST.classify_per_px,
                 "ratio": cycles["vision"] / n / (176 * 144) / (DEFAULT_COST.capture_per_px
                                                               + DEFAULT_COST.classify_per_px)})
    return rows


if __name__ == "__main__":
    from benchmarks.__main__ import format_table

    print(format_table(run()))
