import numpy as np
import pytest

from world.arena import BUILTIN, GATE, WALL, ArenaFormatError, load_arena, parse_arena_png, parse_arena_text

GOOD = """; a comment
name: tiny
cell_cm: 50
heading: 0
..W.
.G..
S...
"""


def test_parse_text_header_and_grid():
    a = parse_arena_text(GOOD, "tiny.txt")
    assert (a.name, a.cell_m, a.heading_deg, a.start) == ("tiny", 0.5, 0.0, (2, 0))
    assert a.grid[0, 2] == WALL and a.grid[1, 1] == GATE and a.grid[2, 0] == 0
    assert a.cell_center(2, 0) == (0.25, 0.25)
    assert a.cell_of(0.25, 0.25) == (2, 0) and a.cell_of(1.9, 1.4) == (0, 3) and a.cell_of(-0.1, 0) is None


def test_text_round_trip():
    a = parse_arena_text(GOOD, "tiny.txt")
    b = parse_arena_text(a.to_text(), "again")
    assert np.array_equal(a.grid, b.grid) and a.start == b.start and a.cell_m == b.cell_m


@pytest.mark.parametrize(
    "text, where, what",
    [
        ("..\n.S.\n", ":2:3", "row has 3 cells"),
        ("..\nSX\n", ":2:2", "unexpected character 'X'"),
        ("..\n..\n", "found 0 start", "exactly one"),
        ("S.\n.S\n", "found 2 start", "line 1 column 1, line 2 column 2"),
        ("size: 3\nS.\n", ":1:1", "unknown header key 'size'"),
        ("cell_cm: -4\nS.\n", "cell_cm", "positive"),
        ("; only a comment\n", "no grid rows", "expected rows"),
    ],
)
def test_text_errors_name_the_place(text, where, what):
    with pytest.raises(ArenaFormatError) as info:
        parse_arena_text(text, "bad.txt")
    assert where in str(info.value) and what in str(info.value)
    assert str(info.value).startswith("bad.txt")


def test_png_round_trip_and_errors(tmp_path):
    import cv2

    a = load_arena("arena2")
    path = tmp_path / "a2.png"
    a.to_png(path)
    b = parse_arena_png(path)
    assert np.array_equal(a.grid, b.grid) and a.start == b.start
    image = cv2.imread(str(path))
    image[3, 5] = (10, 20, 30)  # BGR
    cv2.imwrite(str(path), image)
    with pytest.raises(ArenaFormatError, match=r"pixel \(x=5, y=3\) has colour RGB\(30, 20, 10\)"):
        parse_arena_png(path)


def test_png_written_by_someone_else(tmp_path):
    import cv2

    rgb = np.full((4, 5, 3), 255, np.uint8)
    rgb[0, 0] = (0, 0, 0)
    rgb[1, 2] = (255, 255, 0)
    rgb[3, 4] = (0, 255, 0)
    path = tmp_path / "other.png"
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    a = load_arena(str(path))
    assert a.grid[0, 0] == WALL and a.grid[1, 2] == GATE and a.start == (3, 4) and a.grid.shape == (4, 5)


def test_builtin_arenas_match_the_paper():
    counts = {}
    for name in BUILTIN:
        a = load_arena(name)
        assert a.grid.shape == (16, 16) and a.cell_m == 0.25
        assert (a.grid == WALL).any() and (a.grid == GATE).any()
        assert a.grid[a.start] == 0
        counts[name] = len(a.clusters())
    assert counts == {"arena1": 6, "arena2": 7, "arena3": 4}


def test_unknown_arena_lists_builtins():
    with pytest.raises(ArenaFormatError, match="built-ins: arena1, arena2, arena3"):
        load_arena("nowhere.txt")
