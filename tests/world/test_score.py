import numpy as np

from world.arena import load_arena, parse_arena_text
from world.score import accuracy, score_map, team_map

ARENA = parse_arena_text(
    """W...
W..G
....
S.WW
""",
    "hand.txt",
)


def test_blank_map_score_is_cells_minus_twice_occupied():
    s = score_map(np.zeros((4, 4), np.uint8), ARENA)
    assert s.accuracy_max == 16
    assert s.blank_map_score == 16 - 2 * 5 == s.accuracy_score
    assert (s.clusters_total, s.clusters_found, s.coverage) == (3, 0, 0.0)


def test_perfect_map_scores_max_and_full_coverage():
    m = ARENA.occupied().astype(np.uint8) * 128
    s = score_map(m, ARENA)
    assert s.accuracy_score == 16 and s.coverage == 1.0 and s.clusters_found == 3


def test_each_wrong_cell_costs_two_and_one_cell_finds_a_cluster():
    m = np.zeros((4, 4), np.uint8)
    m[0, 0] = 1  # one cell of the two-cell wall cluster: cluster found
    m[2, 1] = 200  # a false landmark
    s = score_map(m, ARENA)
    assert s.accuracy_score == s.blank_map_score + 2 - 2
    assert s.clusters_found == 1 and abs(s.coverage - 1 / 3) < 1e-12


def test_diagonal_cells_are_one_cluster():
    a = parse_arena_text("W..\n.W.\n..S\n", "diag")
    assert len(a.clusters()) == 1


def test_accuracy_and_team_map():
    a = np.array([[0, 5], [0, 0]], np.uint8)
    b = np.array([[9, 1], [0, 0]], np.uint8)
    assert team_map([a, b]).tolist() == [[9, 5], [0, 0]]
    assert accuracy(np.array([[True, False]]), np.array([[True, True]])) == 0


def _split_identity_holds(grid, arena):
    s = score_map(grid, arena)
    cells = arena.grid.size
    assert (cells - s.accuracy_score) % 2 == 0
    assert s.wrong_cells == (cells - s.accuracy_score) // 2
    assert s.false_touching + s.false_alone + s.missed_obstacles == s.wrong_cells
    assert s.false_touching + s.false_alone == s.false_obstacles
    return s


def test_wrong_cell_split_adds_up_to_cells_minus_accuracy_over_two():
    from hypothesis import given, settings
    from hypothesis import strategies as st
    from hypothesis.extra.numpy import arrays

    arena = load_arena("arena1")

    @settings(max_examples=80, deadline=None)
    @given(arrays(np.uint8, (16, 16), elements=st.sampled_from([0, 0, 0, 128, 255])))
    def check(grid):
        _split_identity_holds(grid, arena)

    check()


def test_wrong_cell_split_names_fat_lone_and_missed_cells():
    arena = load_arena("arena1")  # walls at (2, 2), (2, 3), (3, 2); gates at (2, 11), (3, 11) ...
    grid = arena.occupied().astype(np.uint8) * 200
    grid[2, 4] = 130  # beside the wall at (2, 3): fattening
    grid[0, 8] = 130  # nowhere near anything
    grid[3, 11] = 0  # a gate cell missed
    s = _split_identity_holds(grid, arena)
    assert (s.false_touching, s.false_alone, s.missed_obstacles) == (1, 1, 1)
    assert s.accuracy_score == 256 - 2 * 3
