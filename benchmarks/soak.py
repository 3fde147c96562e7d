"""`python -m benchmarks.soak`: many robots for a long simulated time; memory, counters and queues watched.

Why: a mission that leaks a few kilobytes a second, a counter that wraps, or a buffer that only grows shows up
after minutes, never in a test's seconds. Every simulated minute this samples the process's resident memory
(VmRSS), every counter of every robot (every field of every `*Counters` object) and the
length of every container reachable from each robot (lists, dicts, sets, deques, byte buffers, up to a fixed
depth). It then reports the memory at 5 and at the last minute, counters that went down (a wrap or a reset) or
passed 2^31 (the phone's int32), and containers that kept growing through the second half of the run, each by
its path (e.g. `Rogue.hw.phone.team._log`). The scoreboard's per-second curves grow by design and are not
robots' state.

    python -m benchmarks.soak --agents 8 --minutes 30 --json runs/soak.json
"""

from __future__ import annotations

import argparse
import array
import collections
import contextlib
import ctypes
import json
import os
import re
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from world.arena import load_arena

INT32_MAX = (1 << 31) - 1
DEPTH = 6  # attribute levels followed from each robot: deep enough for every buffer, short of the whole heap
_CONTAINERS = (list, dict, set, collections.deque, bytearray, bytes, array.array)
SKIP = ("mission",)  # back-references to the mission, whose scoreboard keeps per-second curves by design
# One entry per simulated second by design: the pose and dead-reckoning errors metrics.json averages. They are
# the run's record (8 bytes a robot-second), reported apart from the state that should stay bounded.
BY_DESIGN = (".embodiment.pose_errors", ".embodiment.dr_errors")


def rss_mib() -> float:
    """This process's resident set size, from /proc (what the kernel charges the run, not what Python asked for)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


class _Mallinfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                       "fsmblks", "uordblks", "fordblks", "keepcost")]


def _glibc() -> ctypes.CDLL | None:
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6")
        libc.mallinfo2.restype = _Mallinfo2
        return libc
    return None


_LIBC = _glibc()
_PYMALLOC = {"arenas allocated current": "py_arenas", "bytes in allocated blocks": "py_in_use_mib",
             "bytes in available blocks": "py_free_mib"}


def _pymalloc_stats() -> dict[str, float]:
    """Python's small-object allocator: its 1 MiB arenas and the bytes in blocks in use and free in them (read
    from `sys._debugmallocstats`, which only writes to the C stderr)."""
    with tempfile.TemporaryFile(mode="w+") as tmp:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(tmp.fileno(), 2)
        try:
            sys._debugmallocstats()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        tmp.seek(0)
        text = tmp.read()
    out: dict[str, float] = {}
    for match in re.finditer(r"^# ([a-z ]+?)\s*=\s*([\d,]+)$", text, re.M):
        key = _PYMALLOC.get(match.group(1))
        if key is not None:
            value = int(match.group(2).replace(",", ""))
            out[key] = value if key == "py_arenas" else value / 2**20
    return out


def heap_view() -> dict[str, float]:
    """Where the resident memory is: anonymous vs file-backed pages and threads (/proc), the C allocator's bytes
    in use and free-but-kept over all its arenas (glibc `mallinfo2`, which also counts the threads of Zenoh's
    runtime), and Python's own arenas. RSS that rises while both allocators' bytes in use stay flat is memory
    freed but not returned, not a leak."""
    status = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines() if ":" in line)
    out: dict[str, float] = {"anon_mib": int(status["RssAnon"].split()[0]) / 1024,
                             "file_mib": int(status["RssFile"].split()[0]) / 1024,
                             "threads": int(status["Threads"])}
    if _LIBC is not None:
        info = _LIBC.mallinfo2()
        out.update({"c_in_use_mib": info.uordblks / 2**20, "c_free_mib": info.fordblks / 2**20,
                    "c_mmap_mib": info.hblkhd / 2**20})
    out.update(_pymalloc_stats())
    out["py_blocks"] = sys.getallocatedblocks()
    return out


def walk(root: object, prefix: str, depth: int = DEPTH) -> tuple[dict[str, int], dict[str, int]]:
    """(container lengths, counter values) by attribute path, each object visited once."""
    sizes: dict[str, int] = {}
    counters: dict[str, int] = {}
    seen: set[int] = set()
    stack = [(root, prefix, depth, False)]
    while stack:
        obj, path, left, in_counters = stack.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if isinstance(obj, _CONTAINERS):
            sizes[path] = len(obj)
            if isinstance(obj, dict) and left > 0:
                for k, v in list(obj.items())[:64]:
                    stack.append((v, f"{path}[{k!r}]", left - 1, in_counters))
            continue
        attrs = getattr(obj, "__dict__", None)
        if attrs is None or left <= 0 or type(obj).__module__.split(".")[0] in ("numpy", "zenoh", "builtins"):
            continue
        for name, value in list(attrs.items()):
            child = f"{path}.{name}"
            if isinstance(value, bool) or name in SKIP:
                continue
            if isinstance(value, int):
                if in_counters:
                    counters[child] = value
                continue
            stack.append((value, child, left - 1,
                          in_counters or "counters" in name or type(value).__name__.endswith("Counters")))
    return sizes, counters


_MISSING = -(1 << 63)  # a path not reached in a sample (lengths and counters are never this)


class Columns:
    """Every path seen so far, each string kept once, and its column: a sample is then one array of numbers, 8
    bytes a path. Kept as a dict of fresh path strings and ints, each of the ~3,000 paths cost ~150 bytes a sample,
    0.4 MiB a simulated minute for 8 robots: the first soaks measured that as the mission's own growth."""

    def __init__(self) -> None:
        self.index: dict[str, int] = {}

    def row(self, values: Mapping[str, int]) -> Row:
        for path in values:
            self.index.setdefault(path, len(self.index))
        data = array.array("q", [_MISSING]) * len(self.index)
        for path, value in values.items():
            data[self.index[path]] = value
        return Row(self, data)


class Row(Mapping):
    """One sample's values by path (a read-only mapping over `Columns`)."""

    __slots__ = ("columns", "data")

    def __init__(self, columns: Columns, data: array.array) -> None:
        self.columns, self.data = columns, data

    def __getitem__(self, path: str) -> int:
        i = self.columns.index.get(path)
        if i is None or i >= len(self.data) or self.data[i] == _MISSING:
            raise KeyError(path)
        return self.data[i]

    def __iter__(self) -> Iterator[str]:
        data = self.data
        return (path for path, i in self.columns.index.items() if i < len(data) and data[i] != _MISSING)

    def __len__(self) -> int:
        return sum(1 for value in self.data if value != _MISSING)


@dataclass
class Sample:
    minute: float
    rss_mib: float
    sizes: Mapping[str, int] = field(repr=False)
    counters: Mapping[str, int] = field(repr=False)
    heap: dict[str, float] = field(default_factory=dict, repr=False)


class Watcher:
    """A mission recorder (attach/tick/sample) that samples once a simulated minute and changes nothing."""

    def __init__(self, every_s: int = 60) -> None:
        self.every_s = every_s
        self.samples: list[Sample] = []
        self.mission = None
        self._sizes, self._counters = Columns(), Columns()

    def attach(self, mission) -> None:  # noqa: ANN001 - sim.mission.Mission
        self.mission = mission

    def tick(self, now_us: int) -> None:
        pass

    def sample(self, now_us: int) -> None:
        second = now_us // 1_000_000
        if second % self.every_s:
            return
        sizes: dict[str, int] = {}
        counters: dict[str, int] = {}
        for robot in self.mission.robots:
            s, c = walk(robot, robot.name)
            sizes.update(s)
            counters.update(c)
        rss = rss_mib()  # before the sample is stored: what the run holds, not the watcher's record of it
        self.samples.append(Sample(second / 60, rss, self._sizes.row(sizes), self._counters.row(counters),
                                   heap_view()))


def findings(samples: list[Sample]) -> dict:
    """What the samples show: memory at 5 min and at the end, counters that fell or passed int32, containers that
    grew through the whole second half (each sample at least the one before, more at the end than midway and than
    three quarters through: a bounded cache that has filled up stops there)."""
    first, last = samples[0], samples[-1]
    at5 = min(samples, key=lambda s: abs(s.minute - 5))
    half = [s for s in samples if s.minute >= last.minute / 2]
    fell, big = [], []
    for path in last.counters:
        values = [s.counters[path] for s in samples if path in s.counters]
        if any(b < a for a, b in zip(values, values[1:], strict=False)):
            fell.append(path)
        if values and max(values) > INT32_MAX:
            big.append(path)
    growing, by_design = [], []
    for path, end in last.sizes.items():
        values = [s.sizes.get(path, 0) for s in half]
        late = values[len(values) // 2] if values else 0  # three quarters through the run
        if len(values) >= 3 and end > values[0] + 8 and end > late and all(
                b >= a for a, b in zip(values, values[1:], strict=False)):
            (by_design if path.endswith(BY_DESIGN) else growing).append(
                {"path": path, "midway": values[0], "end": end, "by_minute": values})
    heap_growth = {key: last.heap[key] - at5.heap[key] for key in last.heap if key in at5.heap}
    return {"rss_mib_first": first.rss_mib, "rss_mib_at_5": at5.rss_mib, "rss_mib_end": last.rss_mib,
            "minute_first": first.minute, "minute_end": last.minute,
            "rss_growth_5_to_end_mib": last.rss_mib - at5.rss_mib,
            "heap_at_5": at5.heap, "heap_end": last.heap, "heap_growth_5_to_end": heap_growth,
            "containers_watched": len(last.sizes), "counters_watched": len(last.counters),
            "largest_container": max(last.sizes.items(), key=lambda kv: kv[1], default=("", 0)),
            "largest_counter": max(last.counters.items(), key=lambda kv: kv[1], default=("", 0)),
            "counters_that_fell": fell, "counters_over_int32": big, "containers_growing": growing,
            "records_growing_by_design": by_design}


def soak(arena: str, agents: int, minutes: float, seed: int, every_s: int = 60, progress: bool = True) -> dict:
    from sim.mission import Mission, MissionConfig

    watcher = Watcher(every_s)
    cfg = MissionConfig(arena=load_arena(arena), agents=agents, minutes=minutes, seed=seed, recorder=watcher)
    started, cpu0 = time.perf_counter(), time.process_time()
    mission = Mission(cfg)
    try:
        metrics = mission.run(progress=progress)
    finally:
        mission.close()
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu0
    out = findings(watcher.samples)
    out.update({"arena": arena, "agents": agents, "minutes": minutes, "seed": seed, "wall_s": wall, "cpu_s": cpu,
                "rss_by_minute": [(s.minute, round(s.rss_mib, 1)) for s in watcher.samples],
                "heap_by_minute": [(s.minute, {k: round(v, 2) for k, v in s.heap.items()}) for s in watcher.samples],
                "team_accuracy": metrics.get("team", {}).get("accuracy")})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.soak", description=__doc__.split("\n")[0])
    parser.add_argument("--arena", default="arena1")
    parser.add_argument("--agents", type=int, default=8)
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every-s", type=int, default=60, help="simulated seconds between samples (default 60)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.agents < 1 or args.minutes <= 0 or args.every_s < 1:
        parser.error("--agents, --minutes and --every-s must be positive")
    out = soak(args.arena, args.agents, args.minutes, args.seed, args.every_s)
    print(f"{args.agents} robots, {args.arena}, {args.minutes:g} simulated min, seed {args.seed}: "
          f"{out['wall_s']:.0f} s wall, {out['cpu_s']:.0f} s CPU")
    print(f"RSS MiB: at {out['minute_first']:g} min {out['rss_mib_first']:.1f}, at 5 min {out['rss_mib_at_5']:.1f}, "
          f"at {out['minute_end']:g} min {out['rss_mib_end']:.1f} (growth {out['rss_growth_5_to_end_mib']:+.1f})")
    growth, at5, end = out["heap_growth_5_to_end"], out["heap_at_5"], out["heap_end"]
    if growth:
        print("of which, 5 min -> end (MiB): " + ", ".join(
            f"{key} {growth[key]:+.2f}" for key in ("anon_mib", "file_mib", "c_in_use_mib", "c_free_mib",
                                                    "c_mmap_mib", "py_in_use_mib", "py_free_mib") if key in growth)
              + f"; Python arenas {at5.get('py_arenas', 0):.0f} -> {end.get('py_arenas', 0):.0f}"
              f", threads {at5['threads']:.0f} -> {end['threads']:.0f}")
    print(f"counters watched {out['counters_watched']}, fell {len(out['counters_that_fell'])}, over int32 "
          f"{len(out['counters_over_int32'])}; largest {out['largest_counter'][0]} = {out['largest_counter'][1]:,}")
    print(f"containers watched {out['containers_watched']}, growing through the second half "
          f"{len(out['containers_growing'])}; largest {out['largest_container'][0]} = {out['largest_container'][1]:,}")
    print(f"per-second records (by design): {len(out['records_growing_by_design'])}, e.g. "
          + ", ".join(f"{g['path']} {g['midway']}->{g['end']}" for g in out["records_growing_by_design"][:2]))
    for g in out["containers_growing"]:
        print(f"  growing: {g['path']}: {g['midway']} -> {g['end']}")
    for path in out["counters_that_fell"] + out["counters_over_int32"]:
        print(f"  counter: {path}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1, default=str))
    bad = out["counters_that_fell"] or out["counters_over_int32"] or out["containers_growing"]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
