"""Scoring a mission from plain records: the same code for `maslam run` and for `maslam world`.

A robot is judged from two things: its `Embodiment` (what the world knows: true pose, path, errors) and a
`PhoneRecord` (what its phone says: map, pose estimates, target, counters). In one process the record is read off
the phone; in the world process it is filled from the robot's REPORT and JOINTS messages. Neither path reaches
into the other's objects, so both give metrics.json files with the same keys computed the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim import report
from sim.embodiment import Embodiment
from sim.export import ros_map
from sim.export.tum import TrajectoryLog
from sim.phone_units import PhonePose, from_phone_point, from_phone_pose
from world.arena import Arena
from world.score import score_map, team_map

# metrics.json per-robot key -> the phone counter it reports (phone_app.app.PhoneStats)
PHONE_COUNTERS = {
    "frames_offered": "frames_offered",
    "frames_processed": "frames_processed",
    "frames_dropped": "frames_dropped_busy",
    "frames_skipped_stepping": "frames_skipped_stepping",
    "vision_skipped_degraded": "vision_skipped_degraded",
    "frames_not_mapped": "frames_not_mapped",
    "particles_final": "particles",
    "commands": "commands_sent",
    "motions_done": "motions_done",
    "alarms": "alarms",
    "team_bytes_sent": "team_bytes_sent",
}


@dataclass
class PhoneRecord:
    """What a robot's phone says about itself, as plain values (phone units: mm and bau)."""

    grid: np.ndarray
    estimate: PhonePose
    dead_reckoning: PhonePose
    target: tuple[int, ...] | None = None
    stats: dict[str, int] = field(default_factory=dict)
    cycles: dict[str, int] = field(default_factory=dict)

    @classmethod
    def blank(cls, rows: int, cols: int, start: PhonePose) -> PhoneRecord:
        """Before the first report: an empty map and the start pose the phone was given."""
        return cls(np.zeros((rows, cols), np.uint8), tuple(start), tuple(start))


@dataclass
class Judged:
    """One robot as the scoring sees it."""

    embodiment: Embodiment
    record: PhoneRecord

    @property
    def name(self) -> str:
        return self.embodiment.name


def occupied_cells(grid: np.ndarray) -> list[list[int]]:
    """[row, col] of every cell > 0, row-major: the map as a list a reader can compare without the grid."""
    return [[int(r), int(c)] for r, c in np.argwhere(np.asarray(grid) > 0)]


def _round(value: float | None, digits: int) -> float | None:
    return None if value is None else round(value, digits)


class Scoreboard:
    """Coverage over time, the time to cover, pose errors, the video of the maps, and the final metrics."""

    def __init__(self, arena: Arena, video_path: Path | None = None) -> None:
        self.arena = arena
        self.video = report.MapVideo(video_path) if video_path is not None else None
        self.coverage_curve: list[tuple[float, float]] = []
        self.time_to_cover_s: float | None = None
        self.trajectories = TrajectoryLog()  # the poses behind the pose errors, for the TUM files

    def sample(self, t_s: float, robots: list[Judged]) -> None:
        """Once per sample period: team coverage from every deployed robot's map, errors of the active ones."""
        grids = [r.record.grid for r in robots if r.embodiment.body is not None]
        if grids:
            coverage = score_map(team_map(grids), self.arena).coverage
            self.coverage_curve.append((t_s, coverage))
            if coverage >= 1.0 and self.time_to_cover_s is None:
                self.time_to_cover_s = t_s
        for r in robots:
            if r.embodiment.active:
                estimate, dead_reckoning = from_phone_pose(r.record.estimate), from_phone_pose(r.record.dead_reckoning)
                r.embodiment.judge(estimate, dead_reckoning)
                self.trajectories.add(r.name, t_s, r.embodiment.body.pose, estimate, dead_reckoning)
        if self.video is not None:
            self.video.add(report.render_maps(self.arena, self.map_views(robots)))

    def metrics(self, robots: list[Judged], settings: dict, minutes: float) -> dict:
        """metrics.json: `settings` (arena, agents, seed, method...) first, then the team's and each robot's score."""
        merged = team_map([r.record.grid for r in robots])
        team = score_map(merged, self.arena)
        seconds = minutes * 60
        per_robot = []
        for r in robots:
            body, rec = r.embodiment, r.record
            own = score_map(rec.grid, self.arena)
            errors, dr = body.pose_errors, body.dr_errors
            row = {
                "name": body.name,
                "accuracy_score": own.accuracy_score,
                "coverage": own.coverage,
                "pose_error_m": _round(errors[-1] if errors else None, 4),
                "mean_pose_error_m": _round(float(np.mean(errors)) if errors else None, 4),
                "dead_reckoning_error_m": _round(float(np.mean(dr)) if dr else None, 4),
                "path_length_m": round(body.path_length_m, 3),
                "deployed_at_s": None if body.deployed_at_us is None else body.deployed_at_us / 1e6,
            }
            row.update({key: int(rec.stats.get(counter, 0)) for key, counter in PHONE_COUNTERS.items()})
            row["team_bytes_per_s"] = round(row["team_bytes_sent"] / seconds, 2)
            row["team_max_message_bytes"] = int(rec.stats.get("team_max_message", 0))
            row["cycles"] = dict(sorted(rec.cycles.items()))
            row["map_cells"] = occupied_cells(rec.grid)
            per_robot.append(row)
        return {
            **settings,
            "sim_seconds": seconds,
            "wall_seconds": None,
            **team.as_dict(),
            "time_to_cover_s": self.time_to_cover_s,
            "cover_horizon_s": seconds,
            "coverage_curve": [[t, round(c, 4)] for t, c in self.coverage_curve],
            "per_robot": per_robot,
            "team_map_cells": occupied_cells(merged),  # [row, col] of every landmark: what map_team.pgm holds
            "arena_cells": occupied_cells(self.arena.occupied()),
        }

    def map_views(self, robots: list[Judged]) -> list[dict]:
        views = []
        for r in robots:
            deployed = r.embodiment.body is not None
            views.append({
                "name": r.name, "grid": r.record.grid,
                "estimate": from_phone_pose(r.record.estimate) if deployed else None,
                "truth": r.embodiment.body.pose if deployed else None,
                "target": from_phone_point(r.record.target),
            })
        return views

    def write_outputs(self, out: Path, metrics: dict, robots: list[Judged], title: str) -> None:
        out = Path(out)
        report.write_json(out / "metrics.json", metrics)
        report.write_png(out / "map.png", report.render_maps(self.arena, self.map_views(robots)))
        report.write_png(out / "coverage.png", report.coverage_plot({"team": self.coverage_curve}, title))
        ros_map.write_maps(out, self.arena.cell_m, {r.name: r.record.grid for r in robots},
                           team_map([r.record.grid for r in robots]), self.arena.occupied())
        self.trajectories.write(out, [r.name for r in robots])

    def close(self) -> None:
        if self.video is not None:
            self.video.close()
