"""Generated arenas (world/arena_gen.py): valid, reachable, the clusters asked for, deterministic by seed."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from world.arena import FREE, GATE, WALL, parse_arena_text
from world.arena_gen import _reachable, arena_specs, generate, load_arena_spec, to_text


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), size=st.sampled_from([16, 17, 20, 24, 32]))
def test_every_generated_arena_is_valid_and_reachable(seed, size):
    arena = generate(seed, size)
    back = parse_arena_text(to_text(arena, seed, size, None), "<generated>")  # the text file parses
    assert back.grid.shape == (size, size) and np.array_equal(back.grid, arena.grid)
    assert back.start == arena.start and back.heading_deg == arena.heading_deg
    r, c = arena.start
    assert r in (0, size - 1) or c in (0, size - 1), "the start is on the border"
    assert arena.grid[r, c] == FREE
    assert _reachable(arena.grid, arena.start)
    assert set(np.unique(arena.grid)) <= {FREE, WALL, GATE}
    assert len(arena.clusters()) >= 1
    # the start heading points into the arena (within 60 degrees of straight in)
    inward = 90.0 if r == size - 1 else 270.0 if r == 0 else 0.0 if c == 0 else 180.0
    off = (arena.heading_deg - inward + 180.0) % 360.0 - 180.0
    assert abs(off) <= 60.0


def test_every_free_cell_is_reached_from_the_start_through_free_cells_only():
    grid = np.zeros((16, 16), np.uint8)
    grid[5, :] = WALL  # a barrier cuts the arena in two
    assert not _reachable(grid, (0, 0))
    grid[5, 7] = GATE  # a gate is not free space: crawling under it is not walking
    assert not _reachable(grid, (0, 0))
    grid[5, 7] = FREE
    assert _reachable(grid, (0, 0))


@pytest.mark.parametrize("k", [1, 4, 9])
def test_the_cluster_count_is_the_one_asked_for(k):
    for seed in range(5):
        assert len(generate(seed, 16, k).clusters()) == k


def test_same_seed_same_arena_other_seed_other_arena():
    a, b, c = generate(7), generate(7), generate(8)
    assert np.array_equal(a.grid, b.grid) and a.start == b.start and a.heading_deg == b.heading_deg
    assert not (np.array_equal(a.grid, c.grid) and a.start == c.start)


def test_shapes_beyond_the_built_in_arenas_appear():
    """Blocks thicker than one cell and gates set in wall barriers: what the built-in arenas lack."""
    thick = barrier = 0
    for seed in range(30):
        g = generate(seed).grid
        wall = g == WALL
        thick += int(np.any(wall[:-1, :-1] & wall[1:, :-1] & wall[:-1, 1:] & wall[1:, 1:]))
        gate = g == GATE
        barrier += int(np.any(gate[:, 1:-1] & (g[:, :-2] == WALL) | gate[:, 1:-1] & (g[:, 2:] == WALL))
                       or np.any(gate[1:-1, :] & (g[:-2, :] == WALL) | gate[1:-1, :] & (g[2:, :] == WALL)))
    assert thick >= 10 and barrier >= 10


def test_bad_sizes_and_counts_are_refused():
    with pytest.raises(ValueError, match="at least 16"):
        generate(1, 12)
    with pytest.raises(ValueError, match="clusters"):
        generate(1, 16, 0)


def test_arena_specs_expand_generated_sets_with_fixed_seeds():
    assert arena_specs("arena1, generated:3") == ["arena1", "gen:1:16", "gen:2:16", "gen:3:16"]
    assert arena_specs("generated:2:24") == ["gen:1:24", "gen:2:24"]
    assert load_arena_spec("gen:2:24").name == "gen24-s2"
    assert load_arena_spec("gen:13").name == "gen16-s13"  # `maslam run --arena gen:13`: the default size
    for bad in ("gen:x", "gen:1:2:3", "gen:", "gen:1:"):
        with pytest.raises(ValueError, match="gen:SEED"):
            load_arena_spec(bad)
    with pytest.raises(ValueError):
        arena_specs("generated:x")
