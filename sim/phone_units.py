"""The world's metres and radians against the phone's integer millimetres and binary angle units (bau).

The phones share the world's frame through sequential deployment, so only the units differ; both directions live
here so the mission, the world process and the scoring convert the same way.
"""

from __future__ import annotations

import math

from phone_app.fixedpoint import BAU_PER_TURN

Pose = tuple[float, float, float]
PhonePose = tuple[int, int, int]


def to_phone_pose(pose: Pose) -> PhonePose:
    x, y, th = pose
    return (int(round(x * 1000)), int(round(y * 1000)), int(round(th / (2 * math.pi) * BAU_PER_TURN)) % BAU_PER_TURN)


def from_phone_pose(pose: PhonePose) -> Pose:
    return (pose[0] / 1000.0, pose[1] / 1000.0, (int(pose[2]) % BAU_PER_TURN) * 2 * math.pi / BAU_PER_TURN)


def from_phone_point(point: tuple[int, ...] | None) -> tuple[float, float] | None:
    return None if point is None else (point[0] / 1000.0, point[1] / 1000.0)
