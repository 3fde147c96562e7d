"""Grid planner: walls block, gates are crawled, unknown costs extra, wall margins, no corner cutting."""

from __future__ import annotations

import numpy as np

from phone_app import planner
from phone_app.planner import CostModel, build_terrain, dijkstra, plan


def _maps(text: str):
    """'.' seen free, '?' unseen, 'W' wall, 'G' gate (landmarks are seen)."""
    rows = [line for line in text.strip().splitlines()]
    grid = np.zeros((len(rows), len(rows[0])), np.uint8)
    seen = np.zeros(grid.shape, bool)
    gates = np.zeros(grid.shape, bool)
    for r, line in enumerate(rows):
        for c, ch in enumerate(line):
            grid[r, c] = 200 if ch in "WG" else 0  # seen many times: hard walls
            seen[r, c] = ch != "?"
            gates[r, c] = ch == "G"
    return grid, seen, gates


def test_path_through_gate_by_crawling():
    grid, seen, gates = _maps("""
.....
WWGWW
.....
""")
    t = build_terrain(grid, seen, gates=gates)
    path = plan(t, (0, 2), (2, 2))
    assert path is not None
    assert path.cells == ((0, 2), (1, 2), (2, 2))
    assert path.crawl == (False, True, False)
    assert path.cost == 2 * planner.ORTHO + CostModel().crawl + 2 * CostModel().wall_margin


def test_gate_treated_as_wall_without_gate_knowledge_and_walls_block():
    grid, seen, gates = _maps("""
.....
WWGWW
.....
""")
    t = build_terrain(grid, seen)  # no gate mask: every landmark is a wall
    assert plan(t, (0, 2), (2, 2)) is None
    dist, _ = dijkstra(t, (0, 0))
    assert dist[2, 0] >= planner.UNREACHABLE


def test_no_diagonal_into_gate_and_no_corner_cutting():
    grid, seen, gates = _maps("""
...
.G.
...
""")
    t = build_terrain(grid, seen, gates=gates, model=CostModel(crawl=0, wall_margin=0))
    path = plan(t, (0, 0), (1, 1))
    assert path.cells == ((0, 0), (0, 1), (1, 1)) or path.cells == ((0, 0), (1, 0), (1, 1))
    grid, seen, _ = _maps("""
.W
W.
""")
    assert plan(build_terrain(grid, seen), (0, 0), (1, 1)) is None


def test_unknown_is_passable_at_a_price_and_seen_route_preferred():
    grid, seen, _ = _maps("""
.???.
.....
""")
    no_border = CostModel(border_margin=False)
    t = build_terrain(grid, seen, model=no_border)
    path = plan(t, (0, 0), (0, 4))
    assert path is not None
    assert all(seen[r, c] for r, c in path.cells)  # detours through seen cells: 4 diag-ish vs 3 unknown
    alone = build_terrain(*_maps(".???.")[:2], model=no_border)
    assert plan(alone, (0, 0), (0, 4)).cost == 4 * planner.ORTHO + 3 * CostModel().unknown


def test_wall_margin_keeps_path_off_the_wall_when_there_is_room():
    grid, seen, _ = _maps("""
.......
.......
.WWWWW.
.......
""")
    t = build_terrain(grid, seen, model=CostModel(border_margin=False))
    path = plan(t, (1, 0), (1, 6))
    assert path is not None
    assert all(r == 0 for r, c in path.cells[1:-1] if 1 <= c <= 5)  # keeps a row away from the wall


def test_wide_robot_on_fine_grid_is_blocked_near_walls():
    grid, seen, _ = _maps("""
.....
.....
..W..
.....
.....
""")
    t = build_terrain(grid, seen, cell_mm=100, model=CostModel(robot_width_mm=250))
    assert t.blocked[1, 1] and t.blocked[3, 3] and not t.blocked[0, 0]


def test_astar_matches_dijkstra_cost():
    rng = np.random.default_rng(4)
    grid = np.where(rng.random((16, 16)) < 0.2, 200, 0).astype(np.uint8)
    seen = rng.random((16, 16)) < 0.6
    gates = rng.random((16, 16)) < 0.3
    grid[0, 0] = grid[15, 15] = 0
    t = build_terrain(grid, seen, gates=gates)
    dist, parent = dijkstra(t, (0, 0))
    path = plan(t, (0, 0), (15, 15))
    if dist[15, 15] >= planner.UNREACHABLE:
        assert path is None
    else:
        assert path.cost == dist[15, 15] == planner.path_from(t, dist, parent, (15, 15)).cost


def test_dijkstra_agrees_with_astar_on_many_random_maps():
    rng = np.random.default_rng(5)
    for _ in range(30):
        n = int(rng.integers(3, 12))
        grid = np.where(rng.random((n, n)) < 0.25, rng.integers(1, 256, (n, n)), 0).astype(np.uint8)
        seen = rng.random((n, n)) < 0.5
        gates = rng.random((n, n)) < 0.4
        start = (int(rng.integers(n)), int(rng.integers(n)))
        t = build_terrain(grid, seen, gates=gates)
        dist, _ = dijkstra(t, start)
        for goal in [(r, c) for r in range(n) for c in range(n)]:
            path = plan(t, start, goal)
            if path is None:
                assert dist[goal] >= planner.UNREACHABLE or t.blocked[goal]
            else:
                assert path.cost == dist[goal]


def test_weak_wall_is_passable_at_a_price_strong_or_bumped_wall_blocks():
    grid, seen, _ = _maps("""
.....
WWWWW
.....
""")
    grid[1, 2] = 128  # seen once: maybe a false landmark
    t = build_terrain(grid, seen)
    path = plan(t, (0, 2), (2, 2))
    assert path is not None and (1, 2) in path.cells
    assert path.cost >= CostModel().soft_cost
    bumped = np.zeros(grid.shape, bool)
    bumped[1, 2] = True
    assert plan(build_terrain(grid, seen, obstacles=bumped), (0, 2), (2, 2)) is None
    assert plan(build_terrain(grid, seen, model=CostModel(soft_below=0)), (0, 2), (2, 2)) is None


def test_border_costs_like_a_wall_margin():
    grid, seen, _ = _maps("""
.....
.....
.....
""")
    t = build_terrain(grid, seen)
    assert t.extra[0, 2] == CostModel().wall_margin and t.extra[1, 2] == 0
    path = plan(t, (1, 0), (1, 4))
    assert [r for r, _ in path.cells] == [1, 1, 1, 1, 1]
