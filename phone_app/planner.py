"""Grid path planning on the robot's own map, with integer costs.

The humanoid walks around walls but crawls under gates (paper, section 4), crawling is slow, and the map is mostly
unknown early on, so a cell has a class (blocked, gate, passable) and an entry cost: 10 per orthogonal step, 14
per diagonal step, plus extra for unknown cells (optimism with a price), for gate cells (crawl), and for cells
next to a wall (the body is about 25 cm wide, the size of a cell: hugging a wall means bumping it). Where the
robot is wider than a cell, cells closer to a wall than half its width are blocked outright.

Diagonal steps may not cut a corner (both orthogonal neighbours must be walkable) and never enter or leave a
gate: the crawl goes straight through. Dijkstra serves the explorer (distances to every cell at once), A* serves
a single path.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

ORTHO = 10
DIAG = 14
UNREACHABLE = np.iinfo(np.int64).max // 4

_MOVES = ((-1, 0, ORTHO), (1, 0, ORTHO), (0, -1, ORTHO), (0, 1, ORTHO),
          (-1, -1, DIAG), (-1, 1, DIAG), (1, -1, DIAG), (1, 1, DIAG))


@dataclass(frozen=True)
class CostModel:
    """Extra entry costs, in the same units as a straight step (10)."""

    unknown: int = 10
    crawl: int = 60
    wall_margin: int = 20
    robot_width_mm: int = 250
    block_threshold: int = 1  # recency at or above which a non-gate landmark counts at all
    # A wall seen only once or twice (recency below this) is passable at `soft_cost`: the camera makes false
    # landmarks, and a robot boxed in by them would never move again. A real wall gets re-seen on approach (its
    # recency rises and it hardens) or is bumped into (bump evidence blocks it). 0 = every landmark blocks.
    soft_below: int = 130
    soft_cost: int = 200
    border_margin: bool = True  # cells along the arena border cost `wall_margin` too


@dataclass
class Terrain:
    """Per-cell planning classes: `blocked` cannot be entered, `gate` is entered by crawling, `extra` is the
    entry cost on top of the step."""

    blocked: np.ndarray  # bool
    gate: np.ndarray  # bool
    extra: np.ndarray  # int64

    @property
    def shape(self) -> tuple[int, int]:
        return self.blocked.shape

    def inside(self, r: int, c: int) -> bool:
        return 0 <= r < self.blocked.shape[0] and 0 <= c < self.blocked.shape[1]


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    out = mask.copy()
    rows, cols = mask.shape
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            if dr == 0 and dc == 0:
                continue
            src = mask[max(0, -dr): rows - max(0, dr), max(0, -dc): cols - max(0, dc)]
            out[max(0, dr): rows - max(0, -dr), max(0, dc): cols - max(0, -dc)] |= src
    return out


def build_terrain(
    grid: np.ndarray,
    seen: np.ndarray,
    *,
    cell_mm: int = 250,
    gates: np.ndarray | None = None,
    obstacles: np.ndarray | None = None,
    known_free: np.ndarray | None = None,
    model: CostModel = CostModel(),
) -> Terrain:
    """Classify cells from the recency grid (landmark = recency > 0), the `seen` mask, an optional `gates` mask
    (landmark cells believed to be gates), bump evidence `obstacles`, and `known_free` cells (where the robot
    has stood)."""
    recency = grid.astype(np.int64)
    landmark = recency >= model.block_threshold
    gate = landmark & (gates.astype(bool) if gates is not None else np.zeros_like(landmark))
    wall = landmark & ~gate
    soft = wall & (recency < model.soft_below)
    if obstacles is not None:
        wall |= obstacles.astype(bool)
        gate &= ~wall
        soft &= ~obstacles.astype(bool)
    if known_free is not None:
        wall &= ~known_free.astype(bool)
        gate &= ~known_free.astype(bool)
    known = seen.astype(bool) | (known_free.astype(bool) if known_free is not None else False)
    half = model.robot_width_mm // 2
    hard = half // cell_mm  # cells fully inside the half-width: no room for the body at all
    hard_wall = wall & ~soft
    blocked = _dilate(hard_wall, hard) if hard else hard_wall.copy()
    # The arena border pushes back like a wall (and the vision does not map it): pad with it for the margin.
    padded = np.pad(wall, 1, constant_values=model.border_margin)
    margin = _dilate(padded, hard + 1)[1:-1, 1:-1] & ~blocked & ~wall
    extra = np.zeros(grid.shape, dtype=np.int64)
    extra += np.where(known | landmark, 0, model.unknown)
    extra += np.where(margin, model.wall_margin, 0)
    extra += np.where(gate, model.crawl, 0)
    extra += np.where(soft & ~blocked, model.soft_cost, 0)
    return Terrain(blocked, gate & ~blocked, extra)


def _step_ok(t: Terrain, r: int, c: int, dr: int, dc: int) -> bool:
    nr, nc = r + dr, c + dc
    if not t.inside(nr, nc) or t.blocked[nr, nc]:
        return False
    if dr and dc:
        if t.gate[r, c] or t.gate[nr, nc]:
            return False
        for ar, ac in ((r + dr, c), (r, c + dc)):
            if t.blocked[ar, ac] or t.gate[ar, ac]:
                return False
    return True


def _move_tables(t: Terrain) -> list[tuple[int, int, list[bool]]]:
    """For each of the 8 moves: (flat index offset, step cost, per-cell 'this move is allowed from here'), built
    with array shifts so that the search loop only does list lookups."""
    rows, cols = t.shape
    walk = ~t.blocked
    plain = walk & ~t.gate
    tables = []
    for dr, dc, step in _MOVES:
        ok = np.zeros((rows, cols), dtype=bool)
        r0, r1 = max(0, -dr), rows - max(0, dr)
        c0, c1 = max(0, -dc), cols - max(0, dc)
        dest = walk[r0 + dr: r1 + dr, c0 + dc: c1 + dc]
        if dr and dc:
            dest = (plain[r0 + dr: r1 + dr, c0 + dc: c1 + dc] & ~t.gate[r0: r1, c0: c1]
                    & plain[r0 + dr: r1 + dr, c0: c1] & plain[r0: r1, c0 + dc: c1 + dc])
        ok[r0:r1, c0:c1] = dest
        tables.append((dr * cols + dc, step, ok.reshape(-1).tolist()))
    return tables


def dijkstra(t: Terrain, start: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Costs from `start` to every cell (UNREACHABLE where there is no way) and the predecessor of each cell as
    a flat index (-1 = none). The start cell may be blocked on the map (a misplaced landmark): we leave it."""
    rows, cols = t.shape
    n = rows * cols
    dist = [UNREACHABLE] * n
    parent = [-1] * n
    extra = t.extra.reshape(-1).tolist()
    tables = _move_tables(t)
    src = start[0] * cols + start[1]
    dist[src] = 0
    heap = [(0, src)]
    while heap:
        d, flat = heapq.heappop(heap)
        if d > dist[flat]:
            continue
        for offset, step, ok in tables:
            if ok[flat]:
                nflat = flat + offset
                nd = d + step + extra[nflat]
                if nd < dist[nflat]:
                    dist[nflat] = nd
                    parent[nflat] = flat
                    heapq.heappush(heap, (nd, nflat))
    return (np.array(dist, dtype=np.int64).reshape(rows, cols), np.array(parent, dtype=np.int64).reshape(rows, cols))


@dataclass(frozen=True)
class Path:
    """Cells from the robot's cell to the goal (both included), total cost, and for each cell whether entering
    it means crawling."""

    cells: tuple[tuple[int, int], ...]
    cost: int
    crawl: tuple[bool, ...]

    def __len__(self) -> int:
        return len(self.cells)


def _path(t: Terrain, parent: np.ndarray, dist: np.ndarray, goal: tuple[int, int]) -> Path | None:
    if dist[goal] >= UNREACHABLE:
        return None
    cols = t.shape[1]
    cells = []
    flat = goal[0] * cols + goal[1]
    while flat >= 0:
        cells.append(divmod(int(flat), cols))
        flat = parent.reshape(-1)[flat]
    cells.reverse()
    return Path(tuple(cells), int(dist[goal]), tuple(bool(t.gate[r, c]) for r, c in cells))


def path_from(t: Terrain, dist: np.ndarray, parent: np.ndarray, goal: tuple[int, int]) -> Path | None:
    """The path to `goal` from a `dijkstra` result (None if unreachable)."""
    return _path(t, parent, dist, goal)


def plan(t: Terrain, start: tuple[int, int], goal: tuple[int, int]) -> Path | None:
    """A* from `start` to `goal` (octile heuristic, admissible because extras are never negative). Ties are
    broken by insertion order, so the same map gives the same path."""
    rows, cols = t.shape
    if not (t.inside(*start) and t.inside(*goal)) or t.blocked[goal]:
        return None
    dist = np.full((rows, cols), UNREACHABLE, dtype=np.int64)
    parent = np.full((rows, cols), -1, dtype=np.int64)
    gr, gc = goal

    def h(r: int, c: int) -> int:
        dr, dc = abs(r - gr), abs(c - gc)
        return ORTHO * max(dr, dc) + (DIAG - ORTHO) * min(dr, dc)

    dist[start] = 0
    counter = 0
    heap = [(h(*start), counter, start[0] * cols + start[1])]
    closed = np.zeros((rows, cols), dtype=bool)
    while heap:
        _f, _n, flat = heapq.heappop(heap)
        r, c = divmod(flat, cols)
        if closed[r, c]:
            continue
        closed[r, c] = True
        if (r, c) == goal:
            break
        d = int(dist[r, c])
        for dr, dc, step in _MOVES:
            if not _step_ok(t, r, c, dr, dc):
                continue
            nr, nc = r + dr, c + dc
            nd = d + step + int(t.extra[nr, nc])
            if nd < dist[nr, nc]:
                dist[nr, nc] = nd
                parent[nr, nc] = flat
                counter += 1
                heapq.heappush(heap, (nd + h(nr, nc), counter, nr * cols + nc))
    return _path(t, parent, dist, goal)
