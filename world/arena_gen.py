"""Generated arenas: random clusters of walls and gates, for measuring on arenas nobody tuned for.

Every setting of the phone was chosen on the three built-in arenas, whose obstacles are mostly one cell thick and
whose start is always near the south-west corner facing north. A generated arena draws, from its own seed:
- K clusters (default about 7 per 16 x 16, scaled with the area), each one of: a solid block 1x1 .. 3x3, an L
  shape, a single cell, a barrier (a straight wall line with one or two gate cells in it), a gate pair;
- every cluster at least one free cell (8-neighbourhood) from every other and from the arena's edge, so the
  clusters the scoring counts (8-connected) are exactly the K drawn, and the ring along the border is free;
- a start cell on the border ring and a start heading pointing into the arena (within 60 deg of straight in,
  in 5 deg steps), with the cells around the start and a few ahead of it kept free (robots enter one after another
  there, and the first walks straight out before exploring);
- every free cell 4-connected to the start through free cells (a placement that would cut space off is redrawn).

The generator is a standalone tool: it draws from `numpy.random.default_rng(seed)`, never from a mission's streams,
so the same seed and size give the same arena on every machine.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from world.arena import FREE, GATE, WALL, Arena, load_arena

MIN_SIZE = 16
CELL_M = 0.25
SHAPES = ("block", "L", "single", "barrier", "gates")
GENERATED_PREFIX = "gen:"  # an arena spec "gen:<seed>:<size>" (see `arena_specs`)


def default_clusters(size: int) -> int:
    """About as many clusters per area as the built-in arenas (6-8 on 16 x 16)."""
    return max(1, round(7 * size * size / (MIN_SIZE * MIN_SIZE)))


def _shape(rng: np.random.Generator, kind: str) -> np.ndarray:
    """One cluster's cells as a small grid of FREE / WALL / GATE."""
    if kind == "block":
        h, w = int(rng.integers(1, 4)), int(rng.integers(1, 4))
        return np.full((h, w), WALL, np.uint8)
    if kind == "single":
        return np.full((1, 1), GATE if rng.random() < 0.3 else WALL, np.uint8)
    if kind == "L":
        a, b = int(rng.integers(2, 5)), int(rng.integers(2, 4))
        s = np.zeros((a, b), np.uint8)
        s[:, 0] = WALL
        s[a - 1, :] = WALL
        return np.ascontiguousarray(np.rot90(s, int(rng.integers(0, 4))))
    if kind == "barrier":
        n = int(rng.integers(3, 7))
        s = np.full((1, n), WALL, np.uint8)
        g = int(rng.integers(1, n - 1))
        s[0, g] = GATE
        if n >= 5 and rng.random() < 0.5:
            s[0, min(g + 1, n - 2)] = GATE
        return s if rng.random() < 0.5 else np.ascontiguousarray(s.T)
    if kind == "gates":
        s = np.full((1, 2), GATE, np.uint8)
        return s if rng.random() < 0.5 else np.ascontiguousarray(s.T)
    raise ValueError(f"unknown cluster shape {kind!r}")


def _reachable(grid: np.ndarray, start: tuple[int, int]) -> bool:
    """Every free cell 4-connected to the start through free cells."""
    rows, cols = grid.shape
    seen = np.zeros_like(grid, dtype=bool)
    seen[start] = True
    todo = deque([start])
    while todo:
        r, c = todo.popleft()
        for nr, nc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if 0 <= nr < rows and 0 <= nc < cols and not seen[nr, nc] and grid[nr, nc] == FREE:
                seen[nr, nc] = True
                todo.append((nr, nc))
    return bool(np.all(seen | (grid != FREE)))


def _start(rng: np.random.Generator, size: int) -> tuple[tuple[int, int], float]:
    """A border-ring cell (not a corner) and a heading into the arena, in degrees (0 east, CCW)."""
    side = int(rng.integers(0, 4))  # 0 south, 1 east, 2 north, 3 west
    k = int(rng.integers(1, size - 1))
    cell, inward = {0: ((size - 1, k), 90.0), 1: ((k, size - 1), 180.0), 2: ((0, k), 270.0),
                    3: ((k, 0), 0.0)}[side]
    heading = (inward + 5.0 * int(rng.integers(-12, 13))) % 360.0
    return cell, heading


def _keep_out(size: int, start: tuple[int, int], heading_deg: float) -> np.ndarray:
    """Cells that must stay free: two cells around the start, and a corridor of four cells along the heading."""
    keep = np.zeros((size, size), bool)
    r0, c0 = start
    keep[max(0, r0 - 2):r0 + 3, max(0, c0 - 2):c0 + 3] = True
    dx, dy = math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg))
    for step in range(1, 9):  # half a cell at a time, four cells out
        r = int(round(r0 - dy * step / 2))
        c = int(round(c0 + dx * step / 2))
        keep[max(0, r - 1):r + 2, max(0, c - 1):c + 2] = True
    return keep


def generate(seed: int, size: int = MIN_SIZE, clusters: int | None = None) -> Arena:
    """A generated arena (see the module docstring). Raises ValueError for a size under 16 or a cluster count the
    arena cannot hold."""
    size, seed = int(size), int(seed)
    if size < MIN_SIZE:
        raise ValueError(f"arena size {size}: must be at least {MIN_SIZE}")
    k = default_clusters(size) if clusters is None else int(clusters)
    if k < 1 or k > size * size // 12:
        raise ValueError(f"{k} clusters: a {size} x {size} arena holds 1 to {size * size // 12}")
    rng = np.random.default_rng(seed)
    start, heading = _start(rng, size)
    keep = _keep_out(size, start, heading)
    grid = np.zeros((size, size), np.uint8)
    placed, attempts = 0, 0
    while placed < k:
        attempts += 1
        if attempts > 200 * k:
            raise ValueError(f"could not place {k} clusters in a {size} x {size} arena (seed {seed})")
        shape = _shape(rng, SHAPES[int(rng.choice(len(SHAPES), p=(0.3, 0.2, 0.15, 0.25, 0.1)))])
        h, w = shape.shape
        if h > size - 4 or w > size - 4:
            continue
        r = int(rng.integers(2, size - 1 - h))  # clusters stay off the border ring and one cell inside it
        c = int(rng.integers(2, size - 1 - w))
        occupied = shape != FREE
        if np.any(keep[r:r + h, c:c + w] & occupied):
            continue
        if np.any(grid[r - 1:r + h + 1, c - 1:c + w + 1] != FREE):  # one free cell from every other cluster
            continue
        trial = grid.copy()
        trial[r:r + h, c:c + w][occupied] = shape[occupied]
        if not _reachable(trial, start):
            continue
        grid = trial
        placed += 1
    return Arena(f"gen{size}-s{seed}", CELL_M, heading, grid, start)


def to_text(arena: Arena, seed: int, size: int, clusters: int | None) -> str:
    """The arena file, with the command that regenerates it as a comment."""
    k = "" if clusters is None else f" --clusters {clusters}"
    return f"; maslam arena generate --seed {seed} --size {size}{k}\n" + arena.to_text()


def arena_specs(text: str) -> list[str]:
    """`--arenas` entries: names, files, and `generated:N[:SIZE]` = N generated arenas, seeds 1..N (fixed, so a
    table names the same arenas on every machine), as specs "gen:<seed>:<size>"."""
    specs: list[str] = []
    for item in (a.strip() for a in text.split(",")):
        if not item:
            continue
        if item.startswith("generated:"):
            parts = item.split(":")
            try:
                n = int(parts[1])
                size = int(parts[2]) if len(parts) > 2 else MIN_SIZE
            except (IndexError, ValueError):
                raise ValueError(f"{item!r}: expected generated:N or generated:N:SIZE") from None
            if n < 1 or size < MIN_SIZE or len(parts) > 3:
                raise ValueError(f"{item!r}: need N >= 1 and SIZE >= {MIN_SIZE}")
            specs += [f"{GENERATED_PREFIX}{s}:{size}" for s in range(1, n + 1)]
        else:
            specs.append(item)
    return specs


def load_arena_spec(spec: str) -> Arena:
    """A built-in name, a file, or a generated arena "gen:<seed>[:<size>]" (`maslam run --arena gen:13` runs the
    arena `maslam arena generate --seed 13` writes)."""
    if spec.startswith(GENERATED_PREFIX):
        parts = spec[len(GENERATED_PREFIX):].split(":")
        try:
            seed, size = (int(v) for v in parts) if len(parts) == 2 else (int(parts[0]), MIN_SIZE)
        except ValueError:
            raise ValueError(f"{spec!r}: expected {GENERATED_PREFIX}SEED or {GENERATED_PREFIX}SEED:SIZE "
                             f"(integers), e.g. {GENERATED_PREFIX}13:16") from None
        if len(parts) > 2:
            raise ValueError(f"{spec!r}: expected {GENERATED_PREFIX}SEED or {GENERATED_PREFIX}SEED:SIZE")
        try:
            return generate(seed, size)
        except ValueError as exc:
            raise ValueError(f"{spec!r}: {exc}") from None
    return load_arena(spec)
