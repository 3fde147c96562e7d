"""`python -m benchmarks.paper_filter` — why a method's maps go wrong: the pose it maps from, or the vision.

One mission (two robots by default). Every time a robot writes a frame onto its map, this harness also knows, from
the world, where the camera really was when the frame was taken, and sorts each wall/gate detection the map takes:
would the cell from the estimate be a true obstacle, and would the cell from the true camera pose? "est bad, true
ok" is a map error the pose made; "both bad" one the vision made. It also reports the heading error at mapping
time, split into the camera's yaw sway (camera against body), the time between taking and applying the frame
(body then against body now) and the filter (estimate against body now).

It reads the truth, so it is a diagnostic, never part of the phone: it wraps one mission's phone objects from the
outside and changes nothing they compute. `--set part.name=value` (part: phone, filter, recency, vision) overrides
one of the amounts a method chooses (phone_app.method.Settings), so an amount the paper leaves open can be tried
without editing the code. `--known-map` writes the true arena into every phone's map before the start (recency 255),
so the filter localises against a perfect map: with `--set recency.decrement=0` it stays so, bar new false cells.
docs/perception.md ("Why the paper filter gets lost") quotes it.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import math
import sys

import numpy as np

from phone_app import method
from phone_app.fixedpoint import BAU_PER_TURN
from phone_app.recency_map import GATE as RGATE
from phone_app.recency_map import WALL as RWALL
from sim.mission import Mission, MissionConfig
from world.arena import GATE
from world.arena_gen import load_arena_spec as load_arena

BAU = BAU_PER_TURN / (2 * math.pi)


def parse_set(items: list[str]) -> dict[str, dict]:
    """["filter.temper_q8=256", ...] -> {"filter": {"temper_q8": 256}} (values as JSON, else strings)."""
    out: dict[str, dict] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        part, dot, name = key.partition(".")
        if not sep or not dot or part not in ("phone", "filter", "recency", "vision"):
            raise ValueError(f"--set {item!r}: expected part.name=value, part one of phone, filter, recency, vision")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out.setdefault(part, {})[name] = value
    return out


@contextlib.contextmanager
def overridden(extra: dict[str, dict]):
    """phone_app.method.settings with these amounts written over every method's choices, for one mission."""
    original = method.settings

    def settings(features: frozenset[str]) -> method.Settings:
        s = original(features)
        for part, values in extra.items():
            getattr(s, part).update(values)
        return s

    method.settings = settings
    try:
        yield
    finally:
        method.settings = original


def _wrap_angle_deg(a_rad: float) -> float:
    return abs(math.degrees((a_rad + math.pi) % (2 * math.pi) - math.pi))


class Watch:
    """Wraps one robot's phone (instance attributes only) to sort the detections its map takes."""

    def __init__(self, robot, truth: np.ndarray, counts: collections.Counter, angles: dict[str, list]) -> None:
        self.robot, self.truth, self.counts, self.angles = robot, truth, counts, angles
        phone = robot.phone
        self._taken = None  # true camera (x mm, y mm, yaw rad, body heading rad) of the frame now pending
        on_frame, observe = phone.on_frame, phone.map.observe

        def watched_on_frame(now_us, frame):
            before = phone._pending
            on_frame(now_us, frame)
            if phone._pending is not None and phone._pending is not before:
                self._taken = self._camera()

        def watched_observe(pose, result):
            if self._taken is not None:
                self._sort(pose, result)
            return observe(pose, result)

        phone.on_frame, phone.map.observe = watched_on_frame, watched_observe

    def _camera(self):
        body = self.robot.embodiment.body
        cam = body.camera_pose()
        return body.x * 1000, body.y * 1000, cam[3], body.theta

    def _sort(self, pose, result) -> None:
        x, y, yaw, heading_then = self._taken
        heading_now = self.robot.embodiment.body.theta
        self.angles["sway"].append(_wrap_angle_deg(yaw - heading_then))
        self.angles["timing"].append(_wrap_angle_deg(heading_now - heading_then))
        self.angles["filter"].append(_wrap_angle_deg(pose[2] / BAU - heading_now))
        self.counts["frames"] += 1
        rmap = self.robot.phone.map
        limit = rmap.params.max_range_mm
        for d in result.detections:
            if d.cls not in ("wall", "gate") or (limit is not None and d.range_mm > limit):
                continue
            est = self._ok(rmap, pose[0], pose[1], pose[2] / BAU, d)
            true = self._ok(rmap, x, y, yaw, d)
            band = "<=1.0 m" if d.range_mm <= 1000 else "1.0-1.25 m" if d.range_mm <= 1250 else ">1.25 m"
            self.counts[(band, est, true)] += 1

    def _ok(self, rmap, x: float, y: float, th: float, d) -> bool:
        a = th + d.bearing_bau / BAU
        c, s = math.cos(a), math.sin(a)
        r, col = rmap.face_cell(np.array([int(x + d.range_mm * c)]), np.array([int(y + d.range_mm * s)]),
                                np.array([int(16384 * c)]), np.array([int(16384 * s)]))
        r, col = int(r[0]), int(col[0])
        return 0 <= r < self.truth.shape[0] and 0 <= col < self.truth.shape[1] and bool(self.truth[r, col])


def preload_truth(rmap, grid: np.ndarray) -> None:
    """Every true obstacle on the phone's map at the largest recency, with its kind (wall or gate)."""
    rmap.grid[:] = np.where(grid > 0, 255, 0).astype(np.uint8)
    rmap.kind[:] = np.where(grid == GATE, RGATE, np.where(grid > 0, RWALL, 0)).astype(np.uint8)


def diagnose(arena: str, seed: int, minutes: float, features: frozenset[str], extra: dict[str, dict],
             agents: int = 2, known_map: bool = False) -> dict:
    """The mission's metrics plus the pose/vision split of every mapped detection."""
    a = load_arena(arena)
    counts: collections.Counter = collections.Counter()
    angles: dict[str, list] = {"sway": [], "timing": [], "filter": []}
    with overridden(extra):
        mission = Mission(MissionConfig(arena=a, agents=agents, minutes=minutes, seed=seed, features=features))
    try:
        for robot in mission.robots:
            if known_map:
                preload_truth(robot.phone.map, a.grid)
            Watch(robot, a.grid > 0, counts, angles)
        metrics = mission.run()
    finally:
        mission.close()
    out = {k: metrics[k] for k in ("accuracy_score", "blank_map_score", "coverage", "false_touching", "false_alone",
                                   "missed_obstacles")}
    out["mean_pose_error_m"] = [r["mean_pose_error_m"] for r in metrics["per_robot"]]
    out["dead_reckoning_error_m"] = [r["dead_reckoning_error_m"] for r in metrics["per_robot"]]
    for name, values in angles.items():
        v = sorted(values) or [0.0]
        out[f"heading_{name}_deg"] = {"median": round(v[len(v) // 2], 1), "p90": round(v[int(len(v) * 0.9)], 1)}
    out["frames_mapped"] = counts.pop("frames", 0)
    out["detections"] = {f"{band}: est {'ok' if e else 'bad'}, true {'ok' if t else 'bad'}": n
                         for (band, e, t), n in sorted(counts.items())}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.paper_filter", description=__doc__.splitlines()[0])
    parser.add_argument("--arena", default="arena1")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--minutes", type=float, default=1.0)
    parser.add_argument("--agents", type=int, default=2)
    parser.add_argument("--method", default=method.PAPER, choices=method.METHODS)
    parser.add_argument("--with", dest="with_", action="append", default=[])
    parser.add_argument("--without", action="append", default=[])
    parser.add_argument("--known-map", action="store_true", help="start every phone with the true map")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="PART.NAME=VALUE")
    args = parser.parse_args(argv)
    try:
        extra = parse_set(args.sets)
        features = method.resolve(args.method, args.with_, args.without)
    except ValueError as exc:
        print(f"paper_filter: {exc}", file=sys.stderr)
        return 2
    out = diagnose(args.arena, args.seed, args.minutes, features, extra, args.agents, args.known_map)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
