import numpy as np

from world.arena import parse_arena_text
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
