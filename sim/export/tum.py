"""TUM trajectories (`timestamp tx ty tz qx qy qz qw`, one pose a line) so `evo_ape tum` can judge a run.

The poses are taken at the scoreboard's sample instants (once a simulated second, only while the robot is active),
which are exactly the instants `mean_pose_error_m` averages over: evo's APE (translation, no alignment) over
`traj_true_<name>.tum` and `traj_est_<name>.tum` is then the same number, not an approximation of it.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from pathlib import Path

from bridge.atomic_file import atomic_write

Pose2D = tuple[float, float, float]  # x, y (m), heading (rad), world frame


def _doubles() -> array:
    return array("d")


@dataclass
class Trajectory:
    """One robot's samples: simulated seconds and the three poses (true, phone estimate, phone dead reckoning).

    Kept as flat arrays of doubles (a pose is three consecutive numbers), not lists of tuples of floats: the log
    grows a sample a robot-second for the whole run, and a tuple of three floats with its list slot costs 144 bytes
    where three doubles cost 24 (docs/soak.md). The numbers are the same doubles, so the TUM files are byte for
    byte what they were."""

    times_s: array = field(default_factory=_doubles)
    true: array = field(default_factory=_doubles)
    estimate: array = field(default_factory=_doubles)
    dead_reckoning: array = field(default_factory=_doubles)

    @staticmethod
    def poses(flat: array) -> list[Pose2D]:
        """(x, y, heading) tuples from one of the flat pose arrays."""
        return list(zip(flat[0::3], flat[1::3], flat[2::3], strict=True))


class TrajectoryLog:
    """Every robot's trajectories, filled by `sim.metrics.Scoreboard.sample`."""

    def __init__(self) -> None:
        self.robots: dict[str, Trajectory] = {}

    def add(self, name: str, t_s: float, true: Pose2D, estimate: Pose2D, dead_reckoning: Pose2D) -> None:
        traj = self.robots.setdefault(name, Trajectory())
        traj.times_s.append(t_s)
        traj.true.extend(true)
        traj.estimate.extend(estimate)
        traj.dead_reckoning.extend(dead_reckoning)

    def write(self, out: Path, names: list[str]) -> list[Path]:
        """traj_true_/traj_est_/traj_dr_<name>.tum for every robot in `names` (empty files for one never
        deployed, so the set of files does not depend on how the run went)."""
        written = []
        for name in names:
            traj = self.robots.get(name, Trajectory())
            for kind, poses in (("true", traj.true), ("est", traj.estimate), ("dr", traj.dead_reckoning)):
                path = Path(out) / f"traj_{kind}_{name}.tum"
                atomic_write(path, tum_text(list(traj.times_s), Trajectory.poses(poses)).encode())
                written.append(path)
        return written


def tum_text(times_s: list[float], poses: list[Pose2D]) -> str:
    """The poses as TUM lines: z = 0, the heading as a rotation about z (quaternion x y z w)."""
    lines = []
    for t, (x, y, th) in zip(times_s, poses, strict=True):
        lines.append(f"{t:.6f} {x:.6f} {y:.6f} 0.000000 0.000000 0.000000 {math.sin(th / 2):.9f} "
                     f"{math.cos(th / 2):.9f}")
    return "".join(line + "\n" for line in lines)
