"""Mission speed: how many times faster than real time a whole single-process mission runs, and where the time goes.

Each row is one measurement of this run beside a physical reference:

- real-time factor for 1, 2, 4 and 8 robots (arena1, seed 0, no video): virtual seconds ÷ host wall seconds and
  ÷ host CPU seconds (the process's, Zenoh's threads included); the reference is 1 (real time: a virtual second
  per host second), so the ratio is the factor itself;
- the same for a lockstep mission over processes (`maslam run --procs`: 2 robots on 2 processes, 8 on 2 and
  on 4): wall seconds of the coordinator's `run()`, CPU seconds of the coordinator's `run()` plus its workers'
  whole lives (start-up included: a child's CPU is only known once it has ended);
- the share of time per subsystem, from a second, instrumented two-robot run: host CPU microseconds (of the
  mission's thread) per deployed robot per 8 ms tick, beside the 8 ms tick itself (the budget a robot would have
  if it ran in real time); the ratio is that subsystem's share of the thread's CPU time. CPU rather than wall
  time, so that other processes on a shared host do not move the split; what the mission waits for (a pty's
  bytes crossing the kernel) is a row of its own, wall minus CPU.

The split is taken from the benchmark side only — the subsystems' classes get timing wrappers on their methods
for the instrumented run (IrDA pumps, controller, servo bank, body, accelerometer, vision, phone parts), the
mission's clocked callbacks are wrapped on the instance and the renderer wherever a module imported it, all put
back afterwards — so no timing code sits in a hot path and the split does not depend on how the mission
assembles a robot. Times are exclusive: a wrapped call inside
another is charged to its own subsystem, not its caller's; the wrappers' own cost (two clock reads each, about
a microsecond) lands in the caller, mostly the "mission loop" row, which is why the real-time factors come from
separate, uninstrumented runs. On a busy host "off CPU" is mostly time the process was runnable but not running.

Robots deploy one every 5 s (sequential deployment), so a short run has fewer robot-seconds than robots × seconds;
each row's name carries the deployed robot-seconds. Each real-time factor is the median of 5 runs (`--repeat N`
or `MASLAM_BENCH_MISSION_REPEAT`), taken in rounds. `MASLAM_BENCH_MISSION_SECONDS` (default 60, long enough for
all eight robots to be out) sets the simulated duration; `python -m benchmarks.bench_mission --seconds 120
--agents 1,2 --procs 2x2` runs it on its own.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence

from sim.mission import Mission, MissionConfig  # the one place this file names the mission's module
from world.arena import load_arena

TICK_US = 8_000
DEFAULT_SECONDS = 60.0
DEFAULT_REPEAT = 5  # the "median of 5"
AGENTS = (1, 2, 4, 8)
PROCS = ((2, 2), (8, 2), (8, 4))  # (robots, processes) of the lockstep rows
SPLIT_AGENTS = 2
US_PER_S = 1_000_000


def _config(agents: int, seconds: float, seed: int = 0) -> MissionConfig:
    return MissionConfig(arena=load_arena("arena1"), agents=agents, minutes=seconds / 60.0, seed=seed,
                         video_path=None)


def _robot_ticks(mission: Mission) -> int:
    """Controller ticks of the mission's robots: one per deployed robot per 8 ms tick."""
    return sum(r.controller.counters.ticks for r in mission.robots)


def measure_procs(agents: int, procs: int, seconds: float) -> dict:
    """One lockstep mission over `procs` processes (`maslam run --procs`): wall seconds of `run()` in the
    coordinator, and CPU seconds of the coordinator during `run()` plus its workers' whole lives (start-up
    included: a worker's CPU is only known once it has ended)."""
    import resource

    from bridge.auth import MissionKey
    from sim import lockstep

    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with lockstep.coordinator(_config(agents, seconds), procs, MissionKey.generate()) as mission:
        setup_s = time.perf_counter() - t0
        wall0, cpu0 = time.perf_counter(), time.process_time()
        mission.run()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        robot_s = sum(len(r.embodiment.pose_errors) for r in mission.judged())  # one judged pose per robot-second
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    workers_cpu = (children.ru_utime - children0.ru_utime) + (children.ru_stime - children0.ru_stime)
    return {"agents": agents, "procs": procs, "seconds": seconds, "wall_s": wall, "cpu_s": cpu + workers_cpu,
            "setup_s": setup_s, "robot_s": robot_s}


def measure_rtf(agents: int, seconds: float) -> dict:
    """One uninstrumented mission: setup time, then wall and CPU seconds of `run()` alone."""
    t0 = time.perf_counter()
    mission = Mission(_config(agents, seconds))
    setup_s = time.perf_counter() - t0
    try:
        wall0, cpu0 = time.perf_counter(), time.process_time()
        mission.run()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        robot_s = _robot_ticks(mission) * TICK_US / US_PER_S
    finally:
        mission.close()
    return {"agents": agents, "seconds": seconds, "wall_s": wall, "cpu_s": cpu, "setup_s": setup_s,
            "robot_s": robot_s}


class SplitTimer:
    """Exclusive CPU and wall time per subsystem for wrapped callables (a nested wrapped call is not charged
    twice). CPU is the calling thread's, so Zenoh's own threads are not in it."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = defaultdict(float)
        self.wall: dict[str, float] = defaultdict(float)
        self._child: list[list[float]] = []  # per open call: [cpu, wall] spent in wrapped calls inside it

    def wrap(self, category: str, fn: Callable) -> Callable:
        cpu_clock, wall_clock = time.thread_time, time.perf_counter
        cpu_totals, wall_totals, child = self.cpu, self.wall, self._child

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            child.append([0.0, 0.0])
            wall0, cpu0 = wall_clock(), cpu_clock()
            try:
                return fn(*args, **kwargs)
            finally:
                cpu, wall = cpu_clock() - cpu0, wall_clock() - wall0
                inner = child.pop()
                cpu_totals[category] += cpu - inner[0]
                wall_totals[category] += wall - inner[1]
                if child:
                    child[-1][0] += cpu
                    child[-1][1] += wall

        return timed

    def wrap_attrs(self, category: str, obj: object, names: Sequence[str]) -> None:
        for name in names:
            setattr(obj, name, self.wrap(category, getattr(obj, name)))


# Subsystem -> the classes and methods charged to it. Patched on the classes for the instrumented run (and put
# back after), so the split does not depend on how the mission assembles a robot; a method a class lacks is skipped.
_PARTS: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    ("IrDA pumps (pty or pipe, SIR, IrLAP, MCP2150)", "bridge.irda.link", "PhoneLink", ("pump",)),
    ("IrDA pumps (pty or pipe, SIR, IrLAP, MCP2150)", "bridge.irda.link", "Mcp2150Link", ("pump",)),
    ("controller tick (bus round trips, playback, guard)", "firmware_emu.controller", "Controller", ("tick",)),
    ("servo physics (advance, positions)", "firmware_emu.bus", "ServoBus", ("advance", "positions")),
    ("body (gait, pose, collisions)", "world.body", "Body", ("update", "joint_torques", "camera_pose",
                                                             "camera_rate", "accel_g")),
    ("accelerometer", "world.accelerometer", "Accelerometer", ("quantise", "sample", "read")),
    ("vision", "phone_app.vision", "Vision", ("process",)),
    ("phone particle filter", "phone_app.localization", "ParticleFilter", ("update",)),
    ("phone recency map", "phone_app.recency_map", "RecencyMap", ("observe",)),
    ("phone radio (L2CAP over Zenoh, team codec)", "phone_app.app", "PhoneApp", ("_poll_radio", "_send_team")),
    ("phone rest (loop, explore, plan, budget)", "phone_app.app", "PhoneApp", ("tick", "on_frame", "on_accel",
                                                                              "ready_for_frame", "frame_not_taken")),
)
_MISSION_LOOP = ("_tick", "_accel_tick", "_frame_tick")
_MISSION_SAMPLE = ("_sample",)


def instrument(mission: Mission, timer: SplitTimer) -> Callable[[], None]:
    """Wrap the subsystems' methods on their classes, the mission's clocked callbacks on the instance, and the
    renderer wherever a module imported it; returns the undo."""
    undo: list[tuple[object, str, object]] = []

    def patch(owner: object, name: str, category: str) -> None:
        # A class: the function it defines itself (inherited ones are left alone); an instance: the bound method.
        original = vars(owner).get(name) if isinstance(owner, type) else getattr(owner, name, None)
        if callable(original):
            undo.append((owner, name, original))
            setattr(owner, name, timer.wrap(category, original))

    for category, module_name, class_name, names in _PARTS:
        cls = getattr(importlib.import_module(module_name), class_name, None)
        for name in names if cls is not None else ():
            patch(cls, name, category)
    for name in _MISSION_LOOP:
        patch(mission, name, "mission loop (scheduling, torques hand-over)")
    for name in _MISSION_SAMPLE:
        patch(mission, name, "scoring and samples (1 Hz)")
    from world import render as render_module

    original_render = render_module.render
    wrapped_render = timer.wrap("render", original_render)
    for module in list(sys.modules.values()):
        if module is not None and module is not render_module and getattr(module, "render", None) is original_render:
            undo.append((module, "render", original_render))
            module.render = wrapped_render

    def restore() -> None:
        for owner, name, original in reversed(undo):
            setattr(owner, name, original)

    return restore


def measure_split(agents: int, seconds: float) -> dict:
    """One instrumented mission: exclusive CPU and wall seconds per subsystem, the run's totals and robot-ticks."""
    timer = SplitTimer()
    mission = Mission(_config(agents, seconds))
    undo = instrument(mission, timer)
    try:
        wall0, cpu0 = time.perf_counter(), time.thread_time()
        mission.run()
        wall, cpu = time.perf_counter() - wall0, time.thread_time() - cpu0
        robot_ticks = _robot_ticks(mission)
        robot_s = robot_ticks * TICK_US / US_PER_S
    finally:
        undo()
        mission.close()
    split = dict(timer.cpu)
    split["other (clock, callbacks, untimed)"] = max(0.0, cpu - sum(split.values()))
    waits = {k: timer.wall[k] - timer.cpu[k] for k in timer.cpu}
    return {"agents": agents, "wall_s": wall, "cpu_s": cpu, "robot_ticks": robot_ticks, "robot_s": robot_s,
            "split": split, "waits": waits}


def median_of(results: list[dict]) -> dict:
    """The runs of one configuration as one result: the median wall and the median CPU seconds (each on its own:
    the run with the median wall time need not be the one with the median CPU time), and how many runs."""
    out = dict(results[0])
    for key in ("wall_s", "cpu_s"):
        out[key] = statistics.median(r[key] for r in results)
    out["runs"] = len(results)
    return out


def rtf_rows(result: dict) -> list[dict]:
    n, secs = result["agents"], result["seconds"]
    procs = f", --procs {result['procs']}" if result.get("procs") else ""
    runs = f", median of {result['runs']}" if result.get("runs", 1) > 1 else ""
    label = f"mission {n} robot{'s' if n > 1 else ''}{procs}, {secs:g} s ({result['robot_s']:.0f} robot-s{runs})"
    wall_x, cpu_x = secs / result["wall_s"], secs / result["cpu_s"]
    return [
        {"name": f"{label}: virtual s / wall s", "value": round(wall_x, 2), "unit": "x real time",
         "reference": 1.0, "ratio": round(wall_x, 2)},
        {"name": f"{label}: virtual s / CPU s", "value": round(cpu_x, 2), "unit": "x real time",
         "reference": 1.0, "ratio": round(cpu_x, 2)},
    ]


def split_rows(result: dict) -> list[dict]:
    n, cpu, ticks = result["agents"], result["cpu_s"], max(1, result["robot_ticks"])
    rows = []
    for category, seconds in sorted(result["split"].items(), key=lambda kv: -kv[1]):
        rows.append({"name": f"mission {n} robots, CPU share: {category}", "value": round(seconds / ticks * 1e6, 1),
                     "unit": "us/robot-tick", "reference": TICK_US, "ratio": round(seconds / cpu, 3)})
    waits = result["waits"]
    category = max(waits, key=waits.get)
    total_wait = max(0.0, result["wall_s"] - cpu)
    rows.append({"name": f"mission {n} robots, off CPU (waiting or preempted), all",
                 "value": round(total_wait / ticks * 1e6, 1),
                 "unit": "us/robot-tick", "reference": TICK_US, "ratio": round(total_wait / result["wall_s"], 3)})
    rows.append({"name": f"mission {n} robots, off CPU (waiting or preempted) in: {category}",
                 "value": round(waits[category] / ticks * 1e6, 1), "unit": "us/robot-tick", "reference": TICK_US,
                 "ratio": round(waits[category] / result["wall_s"], 3)})
    return rows


def run(seconds: float | None = None, agents: Sequence[int] = AGENTS,
        split_agents: int | None = SPLIT_AGENTS, procs: Sequence[tuple[int, int]] = PROCS,
        repeat: int | None = None) -> list[dict]:
    """The benchmark's rows: real-time factors for each robot count, in one process and over processes (the
    CPU figure of a lockstep run includes its workers' start-up), each the median of `repeat` runs taken in
    rounds (every configuration once per round, so a host that slows down part way slows every row alike), then
    the per-subsystem split."""
    if seconds is None:
        seconds = float(os.environ.get("MASLAM_BENCH_MISSION_SECONDS", DEFAULT_SECONDS))
    if repeat is None:
        repeat = int(os.environ.get("MASLAM_BENCH_MISSION_REPEAT", DEFAULT_REPEAT))
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")
    configs = [(measure_rtf, (n, seconds)) for n in agents] + [(measure_procs, (n, p, seconds)) for n, p in procs]
    results: list[list[dict]] = [[] for _ in configs]
    for _ in range(repeat):
        for i, (measure, args) in enumerate(configs):
            results[i].append(measure(*args))
    rows: list[dict] = []
    for runs in results:
        rows.extend(rtf_rows(median_of(runs)))
    if split_agents:
        rows.extend(split_rows(measure_split(split_agents, seconds)))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_mission", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=None, help=f"simulated seconds (default {DEFAULT_SECONDS:g})")
    parser.add_argument("--agents", default=",".join(map(str, AGENTS)), help="robot counts, comma-separated")
    parser.add_argument("--split", type=int, default=SPLIT_AGENTS, help="robots in the instrumented run (0 = none)")
    parser.add_argument("--procs", default=",".join(f"{n}x{p}" for n, p in PROCS),
                        help="lockstep rows as ROBOTSxPROCS, comma-separated (empty: none)")
    parser.add_argument("--repeat", type=int, default=None,
                        help=f"runs per row, the median reported (default {DEFAULT_REPEAT})")
    args = parser.parse_args(argv)
    if args.repeat is not None and args.repeat < 1:
        parser.error(f"--repeat {args.repeat}: must be at least 1")
    from benchmarks.__main__ import format_table

    agents = [int(a) for a in args.agents.split(",") if a]
    procs = [tuple(int(x) for x in item.split("x")) for item in args.procs.split(",") if item]
    print(format_table(run(args.seconds, agents, args.split, procs, args.repeat)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
