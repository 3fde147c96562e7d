"""The shared physical world: one arena and the bodies standing in it.

Robots only meet each other here, so this is where each body learns where the others are before it steps, and
where every body's random stream is derived from one seed (in the order robots were added) so a run repeats.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from world.body import BODY_RADIUS_M, PAPER_NOISE, Body, NoiseProfile, StepEvent

CONTACT_TOLERANCE_M = 0.005  # bodies this close count as touching (a blocked step stops within ~1 mm of contact)


class World:
    """An arena plus named bodies; `update` moves every body by its own servo positions of this tick."""

    def __init__(self, arena, seed: int, noise: NoiseProfile = PAPER_NOISE) -> None:
        self.arena = arena
        self.seed = int(seed)
        self.noise = noise
        self.bodies: dict[str, Body] = {}

    def add_body(self, name: str, pose: tuple[float, float, float] | None = None,
                 noise: NoiseProfile | None = None) -> Body:
        """A new robot at `pose` (default: the arena's start pose, where the paper's robots enter one by one)."""
        if name in self.bodies:
            raise ValueError(f"world already has a body named {name!r}")
        if pose is None:
            pose = self.arena.start_pose()
        x, y = float(pose[0]), float(pose[1])
        if not (0.0 <= x <= self.arena.cols * self.arena.cell_m and 0.0 <= y <= self.arena.rows * self.arena.cell_m):
            raise ValueError(f"body {name!r}: pose ({x:.3f}, {y:.3f}) is outside the arena")
        rng = np.random.default_rng([self.seed, len(self.bodies)])
        body = Body(name, self.arena, (x, y, float(pose[2])), rng, self.noise if noise is None else noise)
        self.bodies[name] = body
        return body

    def update(self, t_us: int, joints: Mapping[str, Sequence[int]]) -> dict[str, list[StepEvent]]:
        """One tick for the bodies named in `joints` (in the order they were added); returns their step events."""
        events: dict[str, list[StepEvent]] = {}
        bodies = self.bodies
        unknown = set(joints) - set(bodies)
        if unknown:
            raise ValueError(f"joints for bodies the world does not have: {sorted(unknown)}")
        for name, body in bodies.items():
            j = joints.get(name)
            if j is None:
                continue
            others = [(b.x, b.y) for other, b in bodies.items() if other != name] if len(bodies) > 1 else ()
            got = body.update(t_us, j, others)
            if got:
                events[name] = got
        return events

    def contacts(self) -> list[tuple[str, str]]:
        """Pairs of robots touching or overlapping now (robot-robot collision check)."""
        names = list(self.bodies)
        out = []
        for i, a in enumerate(names):
            ba = self.bodies[a]
            for b in names[i + 1:]:
                bb = self.bodies[b]
                if math.hypot(ba.x - bb.x, ba.y - bb.y) < 2.0 * BODY_RADIUS_M + CONTACT_TOLERANCE_M:
                    out.append((a, b))
        return out

    def poses(self) -> dict[str, tuple[float, float, float]]:
        """True pose of every body (x, y, theta)."""
        return {name: body.pose for name, body in self.bodies.items()}
