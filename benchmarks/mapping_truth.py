"""`python -m benchmarks.mapping_truth` — where the vision and the cell rule put obstacles, from the true pose.

No filter and no mission: frames rendered from random poses in the free cells of each arena (the camera at its
mounting height and pitch, no sway), the vision of a method, and for each wall/gate detection the map would take
(within its mapping range) the cell the recency map's rule puts it in (`RecencyMap.face_cell`). A cell that is
not a true obstacle is a wrong cell the vision and the cell rule made on their own; each is sorted by what caused
it: a contact on the image's bottom row (its range only an upper bound: `VisionParams.bottom_contacts`), a contact
within 40 mm of a grid corner (which of two cells is a coin toss), or another range error. The true range along
the same bearing comes from the exact grid traversal the LiDAR uses (`world.lidar.cast_rays`).

It reads the truth, so it is a diagnostic: docs/perception.md ("Where the fattening comes from") quotes it.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from phone_app import method
from phone_app.app import APP_RECENCY
from phone_app.fixedpoint import bau_from_rad, rad_from_bau
from phone_app.recency_map import RecencyMap
from phone_app.vision import Vision
from world.arena_gen import arena_specs, load_arena_spec
from world.lidar import cast_rays, obstacle_grid, ring_for
from world.render import DEFAULT_CAMERA, render

CORNER_MM = 40  # a contact this close to a grid corner (both lines) is sorted as a corner case
OFFSET_M = 0.08  # poses lie within this of a free cell's centre (a robot's disc keeps it about there)


def measure(spec: str, frames: int, seed: int, features: frozenset[str], bottom_contacts: bool) -> dict:
    """Counts for one arena: detections mapped, right, wrong (touching a true obstacle or alone) and the causes."""
    arena = load_arena_spec(spec)
    settings = method.settings(features)
    vision_params = method.vision_params(features)
    if bottom_contacts:
        vision_params = dataclasses.replace(vision_params, bottom_contacts=True)
    vision = Vision(DEFAULT_CAMERA, vision_params)
    recency = dataclasses.replace(APP_RECENCY, **settings.recency)
    grid = np.asarray(arena.grid)
    rows, cols = grid.shape
    cell_mm = round(arena.cell_m * 1000)
    rmap = RecencyMap(rows, cols, cell_mm, recency)
    pad = ring_for(arena.cell_m, 3.0)
    padded = obstacle_grid(arena, True, pad)
    rng = np.random.default_rng(seed)
    free = np.argwhere(grid == 0)
    counts: collections.Counter = collections.Counter()
    for _ in range(frames):
        r, c = free[rng.integers(len(free))]
        x, y = arena.cell_center(int(r), int(c))
        x += rng.uniform(-OFFSET_M, OFFSET_M)
        y += rng.uniform(-OFFSET_M, OFFSET_M)
        yaw = rng.uniform(-math.pi, math.pi)
        frame = render(arena, (x, y, DEFAULT_CAMERA.mount_height_m, yaw, DEFAULT_CAMERA.pitch_rad, 0.0), (), rng)
        result = vision.process(frame)
        th = bau_from_rad(yaw)
        for d in result.landmarks():
            if recency.max_range_mm is not None and d.range_mm > recency.max_range_mm:
                continue
            ang = rad_from_bau(th + d.bearing_bau)
            ex = round(x * 1000 + d.range_mm * math.cos(ang))
            ey = round(y * 1000 + d.range_mm * math.sin(ang))
            dx, dy = round(16384 * math.cos(ang)), round(16384 * math.sin(ang))
            rr, cc = (int(v[0]) for v in rmap.face_cell(np.array([ex]), np.array([ey]), np.array([dx]),
                                                         np.array([dy])))
            counts["mapped"] += 1
            if not (0 <= rr < rows and 0 <= cc < cols):
                counts["outside"] += 1
                continue
            if grid[rr, cc]:
                counts["right"] += 1
                continue
            touching = bool(np.any(grid[max(0, rr - 1):rr + 2, max(0, cc - 1):cc + 2]))
            counts["wrong_touching" if touching else "wrong_alone"] += 1
            true_mm = float(cast_rays(padded, pad, arena.cell_m, x, y, np.array([ang]), 3.0)[0]) * 1000
            tx, ty = x * 1000 + true_mm * math.cos(ang), y * 1000 + true_mm * math.sin(ang)
            fx, fy = tx % cell_mm, ty % cell_mm
            corner = min(fx, cell_mm - fx) < CORNER_MM and min(fy, cell_mm - fy) < CORNER_MM
            if d.range_mm - true_mm > 100 and d.range_mm <= 420:
                counts["cause_bottom_row"] += 1
            elif corner:
                counts["cause_corner"] += 1
            else:
                counts["cause_range"] += 1
    return {"arena": arena.name, "frames": frames, **counts}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.mapping_truth", description=__doc__.splitlines()[0])
    ap.add_argument("--arenas", default="generated:5", help="arenas (names, files, generated:N[:SIZE])")
    ap.add_argument("--frames", type=int, default=300, help="random poses per arena")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--method", choices=method.METHODS, default=method.MASLAM)
    ap.add_argument("--bottom-contacts", action="store_true",
                    help="map contacts on the image's bottom row too (VisionParams.bottom_contacts)")
    ap.add_argument("--json", default=None, help="also write the rows here")
    args = ap.parse_args(argv)
    if args.frames < 1:
        ap.error(f"--frames {args.frames}: must be at least 1")
    try:
        specs = arena_specs(args.arenas)
    except ValueError as exc:
        ap.error(str(exc))
    features = method.profile(args.method)
    rows = [measure(s, args.frames, args.seed, features, args.bottom_contacts) for s in specs]
    keys = ("mapped", "right", "wrong_touching", "wrong_alone", "outside", "cause_bottom_row", "cause_corner",
            "cause_range")
    total = {k: sum(r.get(k, 0) for r in rows) for k in keys}
    print("arena        " + "  ".join(f"{k:>16}" for k in keys))
    for r in rows + [{"arena": "all", **total}]:
        print(f"{r['arena']:<12} " + "  ".join(f"{r.get(k, 0):>16}" for k in keys))
    if args.json:
        from sim.report import write_json
        write_json(Path(args.json), rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
