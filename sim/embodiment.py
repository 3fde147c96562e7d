"""A robot's physical self in the simulated world: its body, accelerometer and camera, and what only the world
knows about it (its true path, its pose errors against the phone's estimates).

Shared by the single-process mission and the world process, so a robot moves, is seen and is judged the same
way in both. Each part draws from its own random stream (`sim.streams`): the body's step noise does not depend
on how many frames the camera rendered.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable, Sequence

import cv2
import numpy as np

from sim.streams import RobotStreams
from world.accelerometer import Accelerometer
from world.arena import Arena
from world.body import Body, StepEvent
from world.render import ROBOT_COLOURS_BGR, CameraModel, render

# Render blur 0..1 per rad/s of camera sway (2 rad/s = the full 9 px kernel).
BLUR_PER_RAD_S = 0.5

StepTap = Callable[[str, StepEvent], None]  # (robot name, a completed step): traces and the noise tests


def body_colour(index: int) -> tuple[int, int, int]:
    """The paint on robot `index`'s body, as the other robots' cameras see it."""
    return ROBOT_COLOURS_BGR[index % len(ROBOT_COLOURS_BGR)]


def paint_hue(bgr: tuple[int, int, int]) -> int:
    """The OpenCV hue (0..179) of a paint: the table a phone is configured with to name the teammates it sees
    (PhoneConfig.team_hues), in the units its vision reports a robot's hue in."""
    return int(cv2.cvtColor(np.array([[bgr]], dtype=np.uint8), cv2.COLOR_BGR2HSV)[0, 0, 0])


def error_log() -> array:
    """A robot's per-second pose (or dead-reckoning) errors, the record metrics.json averages: doubles in an array,
    8 bytes a sample where a list of floats takes 32, since it grows for the whole run (docs/soak.md)."""
    return array("d")


def pose_error_m(estimate: tuple[float, float, float], truth: tuple[float, float, float]) -> float:
    return math.hypot(estimate[0] - truth[0], estimate[1] - truth[1])


class Embodied:
    """What the mission's and the world process's robots share: an `embodiment` and the views of it."""

    embodiment: Embodiment

    @property
    def body(self) -> Body | None:
        return self.embodiment.body

    @property
    def active(self) -> bool:
        return self.embodiment.active

    @property
    def gone(self) -> bool:
        return self.embodiment.gone

    @property
    def deployed_at_us(self) -> int | None:
        return self.embodiment.deployed_at_us


class Embodiment:
    """One robot in the world. Not in the arena (no body) until `deploy()`; `gone` once switched off."""

    def __init__(self, index: int, name: str, arena: Arena, streams: RobotStreams,
                 step_tap: StepTap | None = None) -> None:
        self.index = index
        self.name = name
        self.arena = arena
        self._body_rng = streams.generator("body")
        self._camera_rng = streams.generator("camera")
        self.accel = Accelerometer(streams.generator("accelerometer"))
        self._step_tap = step_tap
        self.body: Body | None = None
        self.deployed_at_us: int | None = None
        self.gone = False
        self.path_length_m = 0.0
        self.pose_errors = error_log()
        self.dr_errors = error_log()

    @property
    def active(self) -> bool:
        return self.body is not None and not self.gone

    @property
    def xy(self) -> tuple[float, float]:
        return (self.body.pose[0], self.body.pose[1])

    def deploy(self, now_us: int) -> None:
        self.body = Body(self.name, self.arena, self.arena.start_pose(), self._body_rng)
        self.deployed_at_us = now_us

    def move(self, t_us: int, joint_positions: Sequence[int], others: Sequence[tuple[float, float]]) -> None:
        """One tick of the shafts' positions: the body recognises completed steps and moves."""
        body = self.body
        x0, y0 = body.x, body.y  # what `body.pose` holds, without the tuple
        events = body.update(t_us, joint_positions, others)
        self.path_length_m += math.hypot(body.x - x0, body.y - y0)
        if self._step_tap is not None:
            for event in events:
                self._step_tap(self.name, event)

    def frame(self, camera: CameraModel, others: Sequence[Embodiment]) -> np.ndarray:
        """What the phone's camera sees now (the other robots painted in their colours)."""
        return self.frame_painted(camera, [(o.body.pose[0], o.body.pose[1], body_colour(o.index)) for o in others])

    def frame_painted(self, camera: CameraModel, painted: Sequence[tuple[float, float, tuple[int, int, int]]],
                      ) -> np.ndarray:
        """`frame` with the other robots given as (x, y, paint): where a lockstep run last saw them."""
        x, y, z, yaw, pitch, roll = self.body.camera_pose()
        pose = (x, y, z, yaw, camera.pitch_rad + pitch, roll)  # mounting pitch + gait sway
        blur = min(1.0, self.body.camera_rate() * BLUR_PER_RAD_S)
        return render(self.arena, pose, painted, self._camera_rng, blur=blur, camera=camera)

    def accel_sample(self) -> tuple[int, int, int]:
        return self.accel.sample(self.body.accel_g())

    def judge(self, estimate: tuple[float, float, float], dead_reckoning: tuple[float, float, float]) -> None:
        """Record the phone's pose errors against the truth (once per sample period)."""
        self.pose_errors.append(pose_error_m(estimate, self.body.pose))
        self.dr_errors.append(pose_error_m(dead_reckoning, self.body.pose))
