"""Any picture as an arena: a PNG or JPEG of any size whose cells are uniform squares.

Why tolerant: arenas are drawn in paint programs and saved as JPEG, or scaled up to be seen, so a reader that wants
exactly one pure-coloured pixel per cell refuses nearly every real picture. Here each pixel gets a colour class and
each cell the class most of its pixels have:

- dark (brightest channel below 90) = wall;
- green (OpenCV hue 35..85, saturation and brightness at least 100) = the start cell (at most one);
- light and unsaturated (brightest channel 170 or more, saturation below 60) = free floor;
- anything else, mid grey or coloured (yellow, red, blue...) = gate.

The cell size in pixels is given (`cell_px`) or found: the largest size that divides the picture's width and height
and whose grid lines carry nearly every change of colour class (at most `OFF_GRID_SHARE` of them inside cells; a
thin rim either side of a line counts as on it, so JPEG ringing does not matter). A majority share would not do:
one whole-picture "cell" of a sparse arena is 95 % floor. Each cell must then be uniform (its class in at least
`UNIFORM_SHARE` of its pixels inside the rim). A one-cell start marker pins the size down; a picture with no start
(a black drawing on white) starts at the free cell of the southernmost row nearest the middle, heading north. A
picture with no uniform size gets one error line naming the worst cell, and `--cell-px` as the way out.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from world.arena import FREE, GATE, WALL, ArenaFormatError

START = 3  # a class of pixels only: the start cell is free floor in the grid
CLASS_NAMES = {FREE: "free", WALL: "wall", GATE: "gate", START: "start"}
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
UNIFORM_SHARE = 0.9  # a cell is uniform when this share of its inner pixels has its class
OFF_GRID_SHARE = 0.02  # a cell size fits when at most this share of the colour edges lie inside cells
MAX_CELLS_PER_SIDE = 400  # past this a picture is not an arena drawn cell by cell (and would take hours to run)
MAX_LISTED = 5  # an error names at most this many places, then "and N more"


class ImageArenaError(ArenaFormatError):
    """A picture that is not an arena; one line naming the place and what was expected."""


def classify_pixels(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (H, W) classes FREE / WALL / GATE / START."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    hue, sat, val = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    classes = np.full(rgb.shape[:2], GATE, np.uint8)
    classes[(val >= 170) & (sat < 60)] = FREE
    classes[(hue >= 35) & (hue <= 85) & (sat >= 100) & (val >= 100)] = START
    classes[val < 90] = WALL
    return classes


def _rim(cell_px: int) -> int:
    return 0 if cell_px < 4 else max(1, cell_px // 8)


def cell_votes(classes: np.ndarray, cell_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Per cell: its majority class and the share of its inner pixels (rim left out) that have it."""
    h, w = classes.shape
    rows, cols = h // cell_px, w // cell_px
    blocks = classes[: rows * cell_px, : cols * cell_px].reshape(rows, cell_px, cols, cell_px)
    rim = _rim(cell_px)
    if rim:
        blocks = blocks[:, rim:-rim, :, rim:-rim]
    counts = np.stack([(blocks == k).sum(axis=(1, 3)) for k in (FREE, WALL, GATE, START)], axis=-1)
    total = counts.sum(axis=-1)
    majority = counts.argmax(axis=-1).astype(np.uint8)
    return majority, counts.max(axis=-1) / total


def _candidates(h: int, w: int) -> list[int]:
    """Cell sizes that tile the picture exactly and give no more than MAX_CELLS_PER_SIDE cells a side, largest first."""
    out = [s for s in range(1, min(h, w) + 1) if h % s == 0 and w % s == 0]
    return [s for s in sorted(out, reverse=True) if h // s <= MAX_CELLS_PER_SIDE and w // s <= MAX_CELLS_PER_SIDE]


def _cell_text(r: int, c: int, s: int, share: float, cls: int) -> str:
    return f"cell (row {r}, col {c}) at x={c * s}..{(c + 1) * s - 1}, y={r * s}..{(r + 1) * s - 1} is only " \
           f"{share * 100:.0f} % {CLASS_NAMES[cls]}"


def _capped(items: list[str]) -> str:
    more = len(items) - MAX_LISTED
    return "; ".join(items[:MAX_LISTED]) + (f"; and {more} more" if more > 0 else "")


def _off_grid_share(classes: np.ndarray, s: int) -> float:
    """The share of class changes between neighbouring pixels that do not lie on (within the rim of) a line of the
    s-pixel grid. Every change of a picture made of uniform cells lies on the grid; so does none of a photo's."""
    rim = _rim(s)
    total = off = 0
    # per boundary k (between pixel k-1 and k): the changes across it, columns then rows
    for per_line in ((classes[:, 1:] != classes[:, :-1]).sum(axis=0), (classes[1:] != classes[:-1]).sum(axis=1)):
        pos = np.arange(1, len(per_line) + 1) % s
        on_grid = np.minimum(pos, s - pos) <= rim
        total += int(per_line.sum())
        off += int(per_line[~on_grid].sum())
    return off / total if total else 0.0


def find_cell_px(classes: np.ndarray, source: str) -> int:
    """The largest cell size whose grid lines carry (nearly) every change of class, or an ImageArenaError naming
    the best size tried and its worst cell."""
    h, w = classes.shape
    if not (np.any(classes[:, 1:] != classes[:, :-1]) or np.any(classes[1:] != classes[:-1])):
        raise ImageArenaError(f"{source}: {w}x{h} px of one colour class only: nothing drawn")
    candidates = _candidates(h, w)
    if not candidates:
        raise ImageArenaError(f"{source}: {w}x{h} px has no square cell size that tiles it with at most "
                              f"{MAX_CELLS_PER_SIDE} cells a side; crop it to whole cells or give --cell-px")
    best: tuple[float, int] | None = None
    for s in candidates:
        off = _off_grid_share(classes, s)
        if off <= OFF_GRID_SHARE:
            return s
        if s > 1 and (best is None or off < best[0]):
            best = (off, s)
    where = ""
    if best is not None:
        off, s = best
        majority, share = cell_votes(classes, s)
        r, c = np.unravel_index(int(share.argmin()), share.shape)
        where = (f"; best {s} px with {off * 100:.0f} % of its colour edges inside cells, "
                 + _cell_text(int(r), int(c), s, float(share[r, c]), int(majority[r, c])))
    raise ImageArenaError(f"{source}: {w}x{h} px is not made of uniform square cells (tried {len(candidates)} "
                          f"sizes{where}); give --cell-px")


def grid_from_classes(classes: np.ndarray, cell_px: int, source: str) -> tuple[np.ndarray, tuple[int, int] | None]:
    """The cell grid (FREE / WALL / GATE) and the start cell (None when unmarked); errors list the mixed cells."""
    h, w = classes.shape
    if h % cell_px or w % cell_px:
        raise ImageArenaError(f"{source}: {w}x{h} px is not a whole number of {cell_px}-px cells "
                              f"({w / cell_px:g} x {h / cell_px:g})")
    majority, share = cell_votes(classes, cell_px)
    mixed = np.argwhere(share < UNIFORM_SHARE)
    if len(mixed):
        items = [_cell_text(int(r), int(c), cell_px, float(share[r, c]), int(majority[r, c])) for r, c in mixed]
        raise ImageArenaError(f"{source}: {len(mixed)} of {share.size} cells of {cell_px} px are not uniform: "
                              f"{_capped(items)}")
    starts = [(int(r), int(c)) for r, c in np.argwhere(majority == START)]
    if len(starts) > 1:
        raise ImageArenaError(f"{source}: {len(starts)} start (green) cells; expected at most one: "
                              f"{_capped([f'(row {r}, col {c})' for r, c in starts])}")
    grid = np.where(majority == START, FREE, majority).astype(np.uint8)
    return grid, (starts[0] if starts else None)


def default_start(grid: np.ndarray, source: str) -> tuple[int, int]:
    """No marked start: the free cell of the southernmost row that has one, nearest the middle column."""
    rows, cols = grid.shape
    for r in range(rows - 1, -1, -1):
        free = np.flatnonzero(grid[r] == FREE)
        if len(free):
            return (r, int(free[np.argmin(np.abs(free - (cols - 1) / 2))]))
    raise ImageArenaError(f"{source}: no free cell to start in")


def read_image(path: str | Path) -> np.ndarray:
    """RGB uint8 of a PNG or JPEG (grey, alpha and 16-bit pictures included)."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageArenaError(f"{path}: not a readable PNG or JPEG image")
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.dtype != np.uint8:
        raise ImageArenaError(f"{path}: expected 8- or 16-bit pixels, got {image.dtype}")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if image.shape[2] == 4:
        alpha = image[:, :, 3:4].astype(np.uint16)
        image = (image[:, :, :3] * alpha // 255 + 255 * (255 - alpha) // 255).astype(np.uint8)  # onto white
    return cv2.cvtColor(image[:, :, :3], cv2.COLOR_BGR2RGB)


def load_image_grid(path: str | Path, cell_px: int | None = None) -> tuple[np.ndarray, tuple[int, int], int, bool]:
    """(grid, start, cell_px, start_marked) read from a picture; `cell_px` None = find it."""
    source = str(path)
    if cell_px is not None and cell_px < 1:
        raise ImageArenaError(f"{source}: --cell-px must be at least 1, got {cell_px}")
    classes = classify_pixels(read_image(path))
    s = cell_px if cell_px is not None else find_cell_px(classes, source)
    grid, start = grid_from_classes(classes, s, source)
    marked = start is not None
    if start is None:
        start = default_start(grid, source)
    return grid, start, s, marked
