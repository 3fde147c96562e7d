"""Arenas: the text and PNG formats, the built-in arenas, and the ground truth they imply.

The text format is exact so that arenas written by others load:

- lines starting with `;` are comments; optional `key: value` header lines (`name`, `cell_cm` default 25,
  `heading` start heading in degrees, 0 = east, counter-clockwise positive, default 90) come before the grid;
- grid rows use `.` free, `W` wall, `G` gate, `S` the start cell (exactly one); the first grid line is the north
  row; all rows have the same length;
- PNG arenas use one pixel per cell: black wall, yellow (255,255,0) gate, green (0,255,0) start, white free.

The arena is enclosed by a border robots cannot cross and vision does not map. Every bad file raises
`ArenaFormatError` naming the line and column (or pixel) and what was expected.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from bridge.errors import FileFormatError
from bridge.limits import capped, read_input

FREE, WALL, GATE = 0, 1, 2
_CHAR_TO_CELL = {".": FREE, "W": WALL, "G": GATE, "S": FREE}
_CELL_TO_CHAR = {FREE: ".", WALL: "W", GATE: "G"}
# RGB colours of the PNG format
_PNG_COLOURS = {(0, 0, 0): WALL, (255, 255, 0): GATE, (0, 255, 0): "S", (255, 255, 255): FREE}
BUILTIN = ("arena1", "arena2", "arena3")
# Limits, checked before the expensive part (docs/security.md): the team codec and the world link carry a side in
# one byte (1..255 cells), the phones' poses are int16 millimetres (the arena must fit in 32.767 m), and no file
# bigger than such an arena can need is read at all.
MAX_SIDE = 255
MAX_EXTENT_MM = 32_767
CELL_CM_RANGE = (1.0, 1000.0)
HEADING_RANGE = (-360.0, 360.0)
MAX_TEXT_BYTES = 1024 * 1024
MAX_PNG_BYTES = 64 * 1024 * 1024
MAX_PNG_PIXELS = 8192  # per side, read from the PNG header before decoding
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-. ()+")


class ArenaFormatError(FileFormatError):
    """A bad arena file; the message names the place (file:line:column or pixel) and what was expected."""


@dataclass(frozen=True, eq=False)
class Arena:
    name: str
    cell_m: float
    heading_deg: float
    grid: np.ndarray  # (rows, cols) uint8 of FREE / WALL / GATE; row 0 is north
    start: tuple[int, int]  # (row, col)

    @property
    def rows(self) -> int:
        return int(self.grid.shape[0])

    @property
    def cols(self) -> int:
        return int(self.grid.shape[1])

    @property
    def width_m(self) -> float:
        return self.cols * self.cell_m

    @property
    def height_m(self) -> float:
        return self.rows * self.cell_m

    def cell_center(self, row: int, col: int) -> tuple[float, float]:
        return ((col + 0.5) * self.cell_m, (self.rows - row - 0.5) * self.cell_m)

    def cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        """The cell containing world point (x, y), or None outside the arena."""
        if not (0.0 <= x < self.width_m and 0.0 <= y < self.height_m):
            return None
        return (self.rows - 1 - int(y / self.cell_m), int(x / self.cell_m))

    def start_pose(self) -> tuple[float, float, float]:
        x, y = self.cell_center(*self.start)
        return (x, y, math.radians(self.heading_deg))

    def occupied(self) -> np.ndarray:
        """Ground truth for scoring: a cell is occupied when it holds a wall or a gate."""
        return self.grid != FREE

    def clusters(self) -> list[list[tuple[int, int]]]:
        return clusters_of(self.occupied())

    def to_text(self) -> str:
        lines = [f"name: {self.name}", f"cell_cm: {self.cell_m * 100:g}", f"heading: {self.heading_deg:g}"]
        for r in range(self.rows):
            row = "".join(_CELL_TO_CHAR[int(v)] for v in self.grid[r])
            if r == self.start[0]:
                c = self.start[1]
                row = row[:c] + "S" + row[c + 1 :]
            lines.append(row)
        return "\n".join(lines) + "\n"

    def to_png(self, path: str | Path) -> None:
        rgb = np.full((self.rows, self.cols, 3), 255, np.uint8)
        rgb[self.grid == WALL] = (0, 0, 0)
        rgb[self.grid == GATE] = (255, 255, 0)
        rgb[self.start] = (0, 255, 0)
        if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {path}")


def clusters_of(occupied: np.ndarray) -> list[list[tuple[int, int]]]:
    """8-connected clusters of True cells, in row-major order of their first cell."""
    occ = np.asarray(occupied, bool)
    rows, cols = occ.shape
    label = np.zeros(occ.shape, np.int32)
    out: list[list[tuple[int, int]]] = []
    for r0 in range(rows):
        for c0 in range(cols):
            if not occ[r0, c0] or label[r0, c0]:
                continue
            label[r0, c0] = len(out) + 1
            stack, cells = [(r0, c0)], []
            while stack:
                r, c = stack.pop()
                cells.append((r, c))
                for dr in (-1, 0, 1):
                    for dc in (-1, 0, 1):
                        rr, cc = r + dr, c + dc
                        if 0 <= rr < rows and 0 <= cc < cols and occ[rr, cc] and not label[rr, cc]:
                            label[rr, cc] = len(out) + 1
                            stack.append((rr, cc))
            out.append(sorted(cells))
    return out


def parse_arena_text(text: str, source: str = "<text>") -> Arena:
    header: dict[str, str] = {}
    rows: list[str] = []
    row_lines: list[int] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip("\r").rstrip()
        if not line.strip() or line.lstrip().startswith(";"):
            if rows and not line.strip():
                continue  # blank lines after the grid are tolerated
            continue
        if not rows and ":" in line:
            key, _, value = line.partition(":")
            key = key.strip().lower()
            if key not in ("name", "cell_cm", "heading"):
                raise ArenaFormatError(f"{source}:{lineno}:1: unknown header key {key!r}; expected name, cell_cm "
                                       f"or heading")
            header[key] = value.strip()
            continue
        for col, ch in enumerate(line, start=1):
            if ch not in _CHAR_TO_CELL:
                raise ArenaFormatError(f"{source}:{lineno}:{col}: unexpected character {ch!r}; expected one of "
                                       f"'.' free, 'W' wall, 'G' gate, 'S' start")
        if len(line) > MAX_SIDE:
            raise ArenaFormatError(f"{source}:{lineno}:{MAX_SIDE + 1}: row of {len(line)} cells; an arena has at "
                                   f"most {MAX_SIDE} cells a side")
        if len(rows) == MAX_SIDE:
            raise ArenaFormatError(f"{source}:{lineno}:1: more than {MAX_SIDE} grid rows; an arena has at most "
                                   f"{MAX_SIDE} cells a side")
        if rows and len(line) != len(rows[0]):
            raise ArenaFormatError(f"{source}:{lineno}:{min(len(line), len(rows[0])) + 1}: row has {len(line)} "
                                   f"cells; expected {len(rows[0])} like the first grid row (line {row_lines[0]})")
        rows.append(line)
        row_lines.append(lineno)
    if not rows:
        raise ArenaFormatError(f"{source}: no grid rows found; expected rows of '.', 'W', 'G', 'S'")
    starts = [(r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch == "S"]
    if len(starts) != 1:
        where = ", ".join(f"line {row_lines[r]} column {c + 1}" for r, c in starts)
        raise ArenaFormatError(f"{source}: found {len(starts)} start cells{' (' + where + ')' if where else ''}; "
                               f"expected exactly one 'S'")
    grid = np.array([[_CHAR_TO_CELL[ch] for ch in row] for row in rows], np.uint8)
    cell_cm = _number(header.get("cell_cm", "25"), source, "cell_cm", positive=True, bounds=CELL_CM_RANGE)
    heading = _number(header.get("heading", "90"), source, "heading", bounds=HEADING_RANGE)
    name = _check_name(header.get("name") or Path(source).stem, source)
    return _checked(Arena(name, cell_cm / 100.0, heading, grid, starts[0]), source)


def _check_name(name: str, source: str) -> str:
    """The name becomes part of the run folder (`runs/<name>-2r-s0`): no path separators, no leading dot."""
    if not 1 <= len(name) <= 64 or not set(name) <= _NAME_CHARS or name.startswith("."):
        shown = name if len(name) <= 40 else name[:40] + "..."
        raise ArenaFormatError(f"{source}: header name: {shown!r}: use 1-64 of letters, digits, space and _-.()+, "
                               "not starting with a dot")
    return name


def _checked(arena: Arena, source: str) -> Arena:
    extent_mm = max(arena.rows, arena.cols) * arena.cell_m * 1000
    if extent_mm > MAX_EXTENT_MM:
        raise ArenaFormatError(f"{source}: {arena.rows}x{arena.cols} cells of {arena.cell_m * 100:g} cm is "
                               f"{extent_mm / 1000:.1f} m across; the phones' int16 millimetres reach "
                               f"{MAX_EXTENT_MM / 1000:.3f} m")
    return arena


def _number(value: str, source: str, key: str, positive: bool = False,
            bounds: tuple[float, float] | None = None) -> float:
    shown = value if len(value) <= 24 else f"{value[:24]}... ({len(value):,} characters)"
    if len(value) > 64:
        raise ArenaFormatError(f"{source}: header {key}: {shown!r} is not a number")
    try:
        number = float(value)
    except ValueError:
        raise ArenaFormatError(f"{source}: header {key}: {shown!r} is not a number") from None
    if not math.isfinite(number) or (positive and number <= 0):
        raise ArenaFormatError(f"{source}: header {key}: {shown!r} must be a {'positive ' if positive else ''}"
                               f"finite number")
    if bounds is not None and not bounds[0] <= number <= bounds[1]:
        raise ArenaFormatError(f"{source}: header {key}: {shown} is outside {bounds[0]:g}..{bounds[1]:g}")
    return number


def parse_arena_png(path: str | Path) -> Arena:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ArenaFormatError(f"{path}: not a readable PNG image")
    if image.ndim == 2:
        rgb = np.stack([image] * 3, axis=-1)
    else:
        rgb = cv2.cvtColor(image[:, :, :3], cv2.COLOR_BGR2RGB)
    if rgb.dtype != np.uint8:
        raise ArenaFormatError(f"{path}: expected an 8-bit PNG, got {rgb.dtype}")
    if max(rgb.shape[:2]) > MAX_SIDE:
        raise ArenaFormatError(f"{path}: {rgb.shape[1]}x{rgb.shape[0]} pixels; at one pixel per cell an arena has "
                               f"at most {MAX_SIDE} cells a side")
    # One pass over the whole image (no Python loop per pixel); problems are listed first-few-and-a-count.
    grid = np.zeros(rgb.shape[:2], np.uint8)
    known = np.zeros(rgb.shape[:2], bool)
    start_mask = np.zeros(rgb.shape[:2], bool)
    for colour, kind in _PNG_COLOURS.items():
        hit = np.all(rgb == np.array(colour, np.uint8), axis=-1)
        known |= hit
        if kind == "S":
            start_mask |= hit
        else:
            grid[hit] = kind
    bad_y, bad_x = np.nonzero(~known)
    if len(bad_y):
        first = [(x, y, tuple(int(v) for v in rgb[y, x])) for y, x in zip(bad_y[:5].tolist(), bad_x[:5].tolist(),
                                                                            strict=True)]
        x, y, colour = first[0]
        more = "" if len(bad_y) == 1 else (f" (so do {len(bad_y) - 1:,} more: "
                                           f"{capped([f'x={a} y={b}' for a, b, _ in first[1:]], 4, len(bad_y) - 1)})")
        raise ArenaFormatError(f"{path}: pixel (x={x}, y={y}) has colour RGB{colour}{more}; expected black wall, "
                               f"yellow (255,255,0) gate, green (0,255,0) start or white free")
    starts = [(int(y), int(x)) for y, x in zip(*np.nonzero(start_mask), strict=True)]
    if len(starts) != 1:
        raise ArenaFormatError(f"{path}: found {len(starts)} green start pixels {capped([str(s) for s in starts])}; "
                               "expected exactly one")
    return _checked(Arena(_check_name(Path(path).stem, str(path)), 0.25, 90.0, grid, starts[0]), str(path))


# PNG colour types and the bit depths each allows (PNG specification, IHDR).
_PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
MAX_PNG_CHUNKS = 65_536  # an editor's PNG has a few chunks and IDATs of 8-64 KiB; 64 MiB of 1 KiB IDATs is this many


def _check_png_header(path: Path, data: bytes) -> None:
    """The PNG's structure, before any decoding: signature, IHDR size and fields, and every chunk whole, with its
    CRC, up to IEND, with image data. A decompression bomb is refused here, and so are broken files that cost the
    decoder seconds each (the fuzz campaign found a 45-byte PNG with an invalid colour type that took OpenCV 3 s of
    CPU to refuse)."""
    if not data.startswith(_PNG_SIGNATURE):
        raise ArenaFormatError(f"{path}: not a PNG image (no PNG signature in its first 8 bytes)")
    if len(data) < 33 or data[12:16] != b"IHDR" or data[8:12] != (13).to_bytes(4, "big"):
        raise ArenaFormatError(f"{path}: truncated PNG: no 13-byte IHDR header")
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if not (1 <= width <= MAX_PNG_PIXELS and 1 <= height <= MAX_PNG_PIXELS):
        raise ArenaFormatError(f"{path}: PNG of {width}x{height} pixels; at most {MAX_PNG_PIXELS} a side are read")
    depth, colour, compression, filtering, interlace = data[24:29]
    if depth not in _PNG_DEPTHS.get(colour, ()):
        raise ArenaFormatError(f"{path}: PNG IHDR: colour type {colour} with bit depth {depth} is not a PNG format")
    if compression or filtering or interlace > 1:
        raise ArenaFormatError(f"{path}: PNG IHDR: compression {compression}, filter {filtering}, interlace "
                               f"{interlace}; expected 0, 0 and 0 or 1")
    pos, chunks, image_data = 8, 0, False
    while True:
        if pos + 12 > len(data):
            raise ArenaFormatError(f"{path}: truncated PNG at byte {pos}: no IEND chunk")
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        end = pos + 12 + length
        if not kind.isalpha() or not kind.isascii():
            raise ArenaFormatError(f"{path}: PNG chunk at byte {pos}: type {kind!r} is not four letters")
        if end > len(data):
            raise ArenaFormatError(f"{path}: PNG chunk {kind.decode()} at byte {pos}: {length} bytes, past the end "
                                   f"of the file")
        if zlib.crc32(data[pos + 4:end - 4]) != int.from_bytes(data[end - 4:end], "big"):
            raise ArenaFormatError(f"{path}: PNG chunk {kind.decode()} at byte {pos}: CRC mismatch")
        chunks += 1
        if chunks > MAX_PNG_CHUNKS:
            raise ArenaFormatError(f"{path}: more than {MAX_PNG_CHUNKS:,} PNG chunks")
        image_data |= kind == b"IDAT"
        if kind == b"IEND":
            break
        pos = end
    if not image_data:
        raise ArenaFormatError(f"{path}: PNG without image data (no IDAT chunk before IEND)")


def load_arena(name_or_path: str | Path, cell_px: int | None = None) -> Arena:
    """A built-in arena by name, or a text arena file, or a PNG / JPEG picture (`world.arena_image`: any size of
    uniform square cells, `cell_px` pixels each or found from the picture)."""
    key = str(name_or_path)
    if cell_px is not None and Path(key).suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise ArenaFormatError(f"{key}: --cell-px applies to PNG and JPEG arenas only")
    if key in BUILTIN:
        text = resources.files("world").joinpath(f"arenas/{key}.txt").read_text()
        return parse_arena_text(text, f"{key}.txt")
    path = Path(key)
    if not path.exists():
        raise ArenaFormatError(f"{key}: no such arena file, and not a built-in arena (built-ins: "
                               f"{', '.join(BUILTIN)})")
    suffix = path.suffix.lower()
    is_image = suffix in (".png", ".jpg", ".jpeg")
    try:
        data = read_input(path, "a picture arena" if is_image else "a text arena", MAX_PNG_BYTES if is_image
                          else MAX_TEXT_BYTES)
    except FileFormatError as exc:
        raise ArenaFormatError(str(exc)) from None
    if is_image:
        if suffix == ".png":
            _check_png_header(path, data)  # before decoding: a decompression bomb is refused here
        from world.arena_image import load_image_grid  # it builds on this module's error and cell classes

        grid, start, _cell_px, _marked = load_image_grid(path, cell_px)
        if max(grid.shape) > MAX_SIDE:
            raise ArenaFormatError(f"{path}: {grid.shape[1]}x{grid.shape[0]} cells; an arena has at most {MAX_SIDE} "
                                   "cells a side")
        return Arena(path.stem, 0.25, 90.0, grid, start)
    nul = data.find(b"\0")
    if nul >= 0:
        raise ArenaFormatError(f"{path}: byte {nul}: a NUL byte; a text arena is text (is it a binary file?)")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ArenaFormatError(f"{path}: byte {exc.start}: not UTF-8 text; a text arena is UTF-8") from None
    return parse_arena_text(text, str(path))
