"""`maslam arena`: list the built-in arenas, check or show an arena file (text, PNG, JPEG), convert to text or PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

from tools.cli import UsageError, number_type
from world.arena import BUILTIN, ArenaFormatError, load_arena


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    sub.add_parser("list", help="the built-in arenas with their obstacle clusters")
    check = sub.add_parser("check", help="parse an arena (name or file) and describe it")
    check.add_argument("arena")
    show = sub.add_parser("show", help="what was read from an arena (name or file): the picture's cell size, the grid")
    show.add_argument("arena")
    conv = sub.add_parser("convert", help="write an arena (name or file) as .txt or .png")
    conv.add_argument("arena")
    conv.add_argument("output", type=Path)
    for p in (check, show, conv):
        p.add_argument("--cell-px", type=cell_px_number, default=None,
                       help="PNG/JPEG: pixels per cell side (default: found from the picture)")
    gen = sub.add_parser("generate", help="write a generated arena (random walls and gates) as a text file")
    gen.add_argument("--seed", type=int, required=True, help="the generator's seed (same seed, same arena)")
    gen.add_argument("--size", type=int, default=16, help="cells per side, at least 16 (default 16)")
    gen.add_argument("--clusters", type=int, default=None, help="obstacle clusters (default: ~7 per 16 x 16)")
    gen.add_argument("--out", type=Path, required=True, help="the .txt file to write")


cell_px_number = number_type(int, lambda v: v >= 1, "a whole number of pixels >= 1")


def _load(name: str, cell_px: int | None = None):
    try:
        return load_arena(name, cell_px)
    except ArenaFormatError as exc:
        raise UsageError(str(exc)) from None


def show(name: str, cell_px: int | None) -> str:
    """The arena as read: for a picture, its size, the cell size found (or given) and whether the start was marked;
    then the grid in the text format, so what the picture meant can be checked by eye."""
    lines = []
    path = Path(name)
    if path.suffix.lower() in (".png", ".jpg", ".jpeg") and path.exists():
        from world.arena_image import load_image_grid, read_image

        try:
            grid, start, found_px, marked = load_image_grid(path, cell_px)
            h, w = read_image(path).shape[:2]
        except ArenaFormatError as exc:
            raise UsageError(str(exc)) from None
        how = "given" if cell_px is not None else "found"
        where = "marked" if marked else "not marked: the southernmost free cell nearest the middle"
        lines.append(f"{path}: {w}x{h} px, cells of {found_px} px ({how}), {grid.shape[0]}x{grid.shape[1]} cells, "
                     f"start {start} {where}")
    arena = _load(name, cell_px)
    lines.append(describe(arena))
    lines.append(arena.to_text().rstrip("\n"))
    return "\n".join(lines)


def describe(arena) -> str:
    occ = int(arena.occupied().sum())
    return (f"{arena.name}: {arena.rows}x{arena.cols} cells of {arena.cell_m * 100:g} cm, start {arena.start} heading "
            f"{arena.heading_deg:g} deg, {occ} occupied cells in {len(arena.clusters())} clusters, blank-map score "
            f"{arena.occupied().size - 2 * occ}")


def run(args: argparse.Namespace) -> int:
    if args.action == "list":
        for name in BUILTIN:
            print(describe(load_arena(name)))
    elif args.action == "check":
        print(describe(_load(args.arena, args.cell_px)))
    elif args.action == "show":
        print(show(args.arena, args.cell_px))
    elif args.action == "generate":
        from world import arena_gen

        try:
            arena = arena_gen.generate(args.seed, args.size, args.clusters)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        try:
            args.out.write_text(arena_gen.to_text(arena, args.seed, args.size, args.clusters))
        except OSError as exc:
            raise UsageError(f"cannot write {args.out}: {exc}") from None
        print(describe(arena))
        print(f"wrote {args.out}")
    else:
        arena = _load(args.arena, args.cell_px)
        suffix = args.output.suffix.lower()
        if suffix == ".png":
            arena.to_png(args.output)
        elif suffix == ".txt":
            args.output.write_text(arena.to_text())
        else:
            raise UsageError(f"{args.output}: output must end in .txt or .png")
        print(f"wrote {args.output}")
    return 0
