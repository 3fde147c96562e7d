"""Independent random streams: one `numpy.random.SeedSequence` per mission seed, one child per robot and subsystem.

Why: when one generator fed the body's step noise, the accelerometer and the camera, anything that changed how
often frames were rendered (a slower phone, a different frame policy) also changed the body's physical noise, so
every A/B comparison of phone settings compared different worlds as well. Here robot i's subsystem k draws from
`SeedSequence(seed, spawn_key=(i, k))` (the same as spawning twice from the root), so each stream depends only on
the seed, the robot's index and its own draws: a robot's body noise is the same whatever its phone does, and the
streams of robot i do not depend on how many robots the mission has.

This module is the one place where seeds are derived; everything else asks it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Fixed order: the position is the spawn key, so appending keeps every existing stream; reordering changes them all.
SUBSYSTEMS = ("body", "accelerometer", "camera", "irda_phone", "irda_chip", "radio", "phone", "lidar", "lidar_computer",
              "irda_wire")
# The lab's camera calibration (a robot standing after one step) is not part of any mission: one fixed stream.
CALIBRATION_SEED = 0


@dataclass(frozen=True)
class RobotStreams:
    """Robot `index`'s streams under mission seed `seed`: a Generator or an integer seed per subsystem."""

    seed: int  # 0 <= seed < 2**64
    index: int

    def sequence(self, subsystem: str) -> np.random.SeedSequence:
        try:
            key = SUBSYSTEMS.index(subsystem)
        except ValueError:
            raise KeyError(f"no random stream for {subsystem!r}; streams: {', '.join(SUBSYSTEMS)}") from None
        return np.random.SeedSequence(self.seed, spawn_key=(self.index, key))

    def generator(self, subsystem: str) -> np.random.Generator:
        return np.random.default_rng(self.sequence(subsystem))

    def int_seed(self, subsystem: str) -> int:
        """A 63-bit integer seed, for the engines that seed their own generator (the phone's integer RNG, the
        IrDA stations, the radio)."""
        return int(self.sequence(subsystem).generate_state(1, np.uint64)[0] >> np.uint64(1))


def robot_streams(seed: int, index: int) -> RobotStreams:
    """Any integer seed: a negative one is taken modulo 2**64 (SeedSequence wants non-negative entropy)."""
    return RobotStreams(int(seed) % 2**64, int(index))


def calibration_generator() -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(CALIBRATION_SEED))
