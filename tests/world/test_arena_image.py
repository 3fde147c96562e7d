"""Pictures as arenas: the same arena at any scale, as a JPEG, or drawn black on white, reads as the same grid."""

import cv2
import numpy as np
import pytest

from tools.cli import main
from world.arena import FREE, GATE, WALL, ArenaFormatError, load_arena

CELL = 40


def _rgb(arena, scale: int, start: bool = True) -> np.ndarray:
    rgb = np.full((arena.rows, arena.cols, 3), 255, np.uint8)
    rgb[arena.grid == WALL] = (0, 0, 0)
    rgb[arena.grid == GATE] = (255, 255, 0)
    if start:
        rgb[arena.start] = (0, 255, 0)
    return np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)


def _write(path, rgb, *params) -> str:
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), list(params))
    return str(path)


@pytest.fixture(scope="module")
def arena2():
    return load_arena("arena2")


def test_scaled_pngs_and_a_jpeg_load_to_the_same_grid(tmp_path, arena2):
    one = load_arena(_write(tmp_path / "a1.png", _rgb(arena2, 1)))
    big = load_arena(_write(tmp_path / "a40.png", _rgb(arena2, CELL)))
    jpeg = load_arena(_write(tmp_path / "a40.jpg", _rgb(arena2, CELL), cv2.IMWRITE_JPEG_QUALITY, 75))
    for got in (one, big, jpeg):
        assert np.array_equal(got.grid, arena2.grid) and got.start == arena2.start
    assert np.count_nonzero(arena2.grid == GATE) > 0 and np.count_nonzero(arena2.grid == WALL) > 0


def test_a_drawing_black_on_white_loads_to_the_same_grid(tmp_path, arena2):
    """Off-black walls, mid-grey gates, an off-white page with a little noise, cells of 25 px, no start marked."""
    rng = np.random.default_rng(0)
    s = 25
    page = np.full((arena2.rows * s, arena2.cols * s, 3), 245, np.uint8)
    for (r, c), kind in np.ndenumerate(arena2.grid):
        if kind == WALL:
            cv2.rectangle(page, (c * s, r * s), (c * s + s - 1, r * s + s - 1), (25, 25, 30), -1)
        elif kind == GATE:
            cv2.rectangle(page, (c * s, r * s), (c * s + s - 1, r * s + s - 1), (128, 128, 128), -1)
    page = np.clip(page.astype(int) + rng.integers(-8, 9, page.shape), 0, 255).astype(np.uint8)
    got = load_arena(_write(tmp_path / "drawn.png", page))
    assert np.array_equal(got.grid, arena2.grid)
    r, c = got.start
    assert got.grid[r, c] == FREE and not np.any(arena2.grid[r + 1:] == FREE), "the southernmost free row"


def test_cell_px_given(tmp_path, arena2):
    rgb = _rgb(arena2, CELL)
    path = _write(tmp_path / "a40.png", rgb)
    assert np.array_equal(load_arena(path, cell_px=CELL).grid, arena2.grid)
    with pytest.raises(ArenaFormatError, match=r"not a whole number of 30-px cells"):
        load_arena(path, cell_px=30)
    even = 2 * CELL * (min(arena2.rows, arena2.cols) // 2)
    crop = _write(tmp_path / "crop.png", rgb[:even, :even])
    with pytest.raises(ArenaFormatError, match=rf"cells of {2 * CELL} px are not uniform: cell \(row"):
        load_arena(crop, cell_px=2 * CELL)


def test_a_non_uniform_picture_is_one_located_line(tmp_path, capsys):
    rng = np.random.default_rng(1)
    noise = rng.integers(0, 256, (480, 640, 3)).astype(np.uint8)
    path = _write(tmp_path / "photo.png", noise)
    assert main(["arena", "check", path]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "photo.png" in err
    assert "not made of uniform square cells" in err and "cell (row" in err and "x=" in err and "--cell-px" in err
    assert len(err) < 400, "a capped message, not every pixel"


def test_many_bad_cells_are_capped(tmp_path, arena2):
    rgb = _rgb(arena2, CELL)
    rgb[:, 10::CELL] = (0, 0, 0)  # a black line a quarter into every column of cells
    rgb[:, 11::CELL] = (0, 0, 0)
    rgb[:, 12::CELL] = (0, 0, 0)
    rgb[:, 13::CELL] = (0, 0, 0)
    rgb[:, 14::CELL] = (0, 0, 0)
    with pytest.raises(ArenaFormatError) as info:
        load_arena(_write(tmp_path / "striped.png", rgb), cell_px=CELL)
    text = str(info.value)
    assert "\n" not in text and text.count("cell (row") == 5 and "and " in text and "more" in text


def test_arena_show_prints_what_it_read(tmp_path, capsys, arena2):
    path = _write(tmp_path / "a40.png", _rgb(arena2, CELL))
    assert main(["arena", "show", path]) == 0
    out = capsys.readouterr().out
    assert f"cells of {CELL} px (found)" in out and f"{arena2.rows}x{arena2.cols} cells" in out
    assert arena2.to_text().split("\n", 3)[3].strip() in out, "the grid rows as text"


def test_cell_px_on_a_text_arena_is_a_usage_error(capsys):
    assert main(["arena", "check", "arena1", "--cell-px", "4"]) == 2
    assert "PNG and JPEG" in capsys.readouterr().err
