"""TUM trajectories (`timestamp tx ty tz qx qy qz qw`, one pose a line) so `evo_ape tum` can judge a run.

The poses are taken at the scoreboard's sample instants (once a simulated second, only while the robot is active),
which are exactly the instants `mean_pose_error_m` averages over: evo's APE (translation, no alignment) over
`traj_true_<name>.tum` and `traj_est_<name>.tum` is then the same number, not an approximation of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from bridge.atomic_file import atomic_write

Pose2D = tuple[float, float, float]  # x, y (m), heading (rad), world frame


@dataclass
class Trajectory:
    """One robot's samples: simulated seconds and the three poses (true, phone estimate, phone dead reckoning)."""

    times_s: list[float] = field(default_factory=list)
    true: list[Pose2D] = field(default_factory=list)
    estimate: list[Pose2D] = field(default_factory=list)
    dead_reckoning: list[Pose2D] = field(default_factory=list)


class TrajectoryLog:
    """Every robot's trajectories, filled by `sim.metrics.Scoreboard.sample`."""

    def __init__(self) -> None:
        self.robots: dict[str, Trajectory] = {}

    def add(self, name: str, t_s: float, true: Pose2D, estimate: Pose2D, dead_reckoning: Pose2D) -> None:
        traj = self.robots.setdefault(name, Trajectory())
        traj.times_s.append(t_s)
        traj.true.append(tuple(true))
        traj.estimate.append(tuple(estimate))
        traj.dead_reckoning.append(tuple(dead_reckoning))

    def write(self, out: Path, names: list[str]) -> list[Path]:
        """traj_true_/traj_est_/traj_dr_<name>.tum for every robot in `names` (empty files for one never
        deployed, so the set of files does not depend on how the run went)."""
        written = []
        for name in names:
            traj = self.robots.get(name, Trajectory())
            for kind, poses in (("true", traj.true), ("est", traj.estimate), ("dr", traj.dead_reckoning)):
                path = Path(out) / f"traj_{kind}_{name}.tum"
                atomic_write(path, tum_text(traj.times_s, poses).encode())
                written.append(path)
        return written


def tum_text(times_s: list[float], poses: list[Pose2D]) -> str:
    """The poses as TUM lines: z = 0, the heading as a rotation about z (quaternion x y z w)."""
    lines = []
    for t, (x, y, th) in zip(times_s, poses, strict=True):
        lines.append(f"{t:.6f} {x:.6f} {y:.6f} 0.000000 0.000000 0.000000 {math.sin(th / 2):.9f} "
                     f"{math.cos(th / 2):.9f}")
    return "".join(line + "\n" for line in lines)
