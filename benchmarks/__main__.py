"""`python -m benchmarks` — every benchmark module's rows in one table, each measured value beside its reference.

Each `benchmarks/bench_<area>.py` exposes `run() -> list[dict]` with keys `name`, `value`, `unit`, `reference`
(the value it is compared with: a real bus, the wire rate, the phone's budget) and `ratio` (value / reference, or
as the row explains). `--only AREA` runs one module; `--json PATH` also writes the rows.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
from pathlib import Path


def discover() -> list[str]:
    here = Path(__file__).parent
    return sorted(m.name for m in pkgutil.iter_modules([str(here)]) if m.name.startswith("bench_"))


def format_table(rows: list[dict]) -> str:
    header = ("benchmark", "value", "unit", "reference", "ratio")
    cells = [header] + [
        (
            str(r["name"]),
            _fmt(r["value"]),
            str(r.get("unit", "")),
            _fmt(r.get("reference", "")),
            _fmt(r.get("ratio", "")),
        )
        for r in rows
    ]
    widths = [max(len(c[i]) for c in cells) for i in range(len(header))]
    lines = ["  ".join(c[i].ljust(widths[i]) if i in (0, 2) else c[i].rjust(widths[i]) for i in range(len(c)))
             for c in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1e6 else f"{value:.3e}"
    return str(value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    parser.add_argument("--only", action="append", help="run only bench_<AREA> (repeatable)")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON here")
    args = parser.parse_args(argv)
    names = discover()
    if args.only:
        wanted = {f"bench_{n.removeprefix('bench_')}" for n in args.only}
        unknown = wanted - set(names)
        if unknown:
            parser.error(f"unknown benchmark module(s) {sorted(unknown)}; available: {names}")
        names = [n for n in names if n in wanted]
    rows: list[dict] = []
    for name in names:
        module = importlib.import_module(f"benchmarks.{name}")
        for row in module.run():
            rows.append({"module": name, **row})
    print(format_table(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
