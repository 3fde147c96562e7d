"""`maslam arena`: list the built-in arenas, check an arena file, convert between text and PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

from tools.cli import UsageError
from world.arena import BUILTIN, ArenaFormatError, load_arena


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    sub.add_parser("list", help="the built-in arenas with their obstacle clusters")
    check = sub.add_parser("check", help="parse an arena (name or file) and describe it")
    check.add_argument("arena")
    conv = sub.add_parser("convert", help="write an arena (name or file) as .txt or .png")
    conv.add_argument("arena")
    conv.add_argument("output", type=Path)
    gen = sub.add_parser("generate", help="write a generated arena (random walls and gates) as a text file")
    gen.add_argument("--seed", type=int, required=True, help="the generator's seed (same seed, same arena)")
    gen.add_argument("--size", type=int, default=16, help="cells per side, at least 16 (default 16)")
    gen.add_argument("--clusters", type=int, default=None, help="obstacle clusters (default: ~7 per 16 x 16)")
    gen.add_argument("--out", type=Path, required=True, help="the .txt file to write")


def _load(name: str):
    try:
        return load_arena(name)
    except ArenaFormatError as exc:
        raise UsageError(str(exc)) from None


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
        print(describe(_load(args.arena)))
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
        arena = _load(args.arena)
        suffix = args.output.suffix.lower()
        if suffix == ".png":
            arena.to_png(args.output)
        elif suffix == ".txt":
            args.output.write_text(arena.to_text())
        else:
            raise UsageError(f"{args.output}: output must end in .txt or .png")
        print(f"wrote {args.output}")
    return 0
