"""`maslam experiment`: agents x arenas x seeds, scored in the form of the paper's Table 1 (`sim.experiment`)."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from bridge.errors import LinkError
from phone_app.explore import Policy
from tools.cli import add_mission_arguments, int_list, positive_int
from tools.errors import UsageError

POLICIES = tuple(p.value for p in Policy)  # the explorer's target policies
ROBOTS = ("humanoid", "lidar")  # robot kinds (`maslam run --robot`)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", type=int_list, default=[1, 2, 4], help="agent counts (default 1,2,4)")
    parser.add_argument("--arenas", default="arena1,arena2,arena3", help="comma-separated arenas (names or files)")
    parser.add_argument("--seeds", type=positive_int, default=5, help="seeds per cell: 0..N-1 (default 5)")
    parser.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--jobs", type=positive_int, default=max(1, (os.cpu_count() or 1)),
                        help="worker processes of the embedded Dask cluster (default: one per CPU)")
    parser.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help="run on an existing Dask cluster, e.g. tcp://HOST:8786 or tls://HOST:8786 (default: an "
                             "embedded local cluster, loopback only, mutual TLS)")
    parser.add_argument("--out", type=Path, default=Path("runs/experiment"), help="output folder")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--cover-minutes", type=float, default=None,
                        help="keep a run that has not covered everything by --minutes going, up to this many "
                             "simulated minutes, only to time the cover; the other columns stay at --minutes "
                             "(default: twice --minutes; 0: stop at --minutes)")
    parser.add_argument("--policies", default=None,
                        help="compare target policies in one table, e.g. paper,coordinated (default: --policy)")
    parser.add_argument("--methods", default=None,
                        help="compare methods in one table, e.g. paper,maslam (each with --with/--without; "
                             "default: --method)")
    parser.add_argument("--robots", default="humanoid",
                        help="robot kinds in one table, e.g. humanoid,lidar (the dissertation's LiDAR robots, "
                             "frontier exploration, one row per arena and agent count; default humanoid)")
    parser.add_argument("--resume", action="store_true",
                        help="reuse the runs an earlier sweep into the same --out finished (OUT/runs/*.json, written "
                             "as each run ends); only for the same code: the files do not record its version")
    parser.add_argument("--report-only", action="store_true",
                        help="run nothing: write the tables from the runs an earlier sweep with the same settings "
                             "saved in OUT/runs, pooling only the blocks (arena, agents, seed) every compared variant "
                             "finished (for a sweep stopped part way; the same code, as for --resume)")
    parser.add_argument("--ablation", action="store_true",
                        help="the ablation ladder: the paper, then one feature added at a time up to the default "
                             "method (phone_app.method.LADDER); prints one table with one row per rung")
    add_mission_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from phone_app import method
    from sim import experiment
    from world.arena import ArenaFormatError
    from world.arena_gen import arena_specs, load_arena_spec

    try:
        arenas = arena_specs(args.arenas)
    except ValueError as exc:
        raise UsageError(f"--arenas: {exc}") from None
    if not arenas:
        raise UsageError("--arenas: no arena given")
    for a in arenas:
        try:
            arena = load_arena_spec(a)
        except (ArenaFormatError, ValueError) as exc:
            raise UsageError(str(exc)) from None
        if a.startswith("gen:"):
            seed, size = a[4:].split(":")
            print(f"arena {arena.name}: maslam arena generate --seed {seed} --size {size}")
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create {args.out}: {exc}") from None
    policies = [args.policy] if args.policies is None else [p.strip() for p in args.policies.split(",") if p.strip()]
    unknown = [p for p in policies if p not in POLICIES]
    if unknown or not policies:
        raise UsageError(f"--policies: {', '.join(unknown) or 'none given'}: choose from {', '.join(POLICIES)}")
    cover = 2 * args.minutes if args.cover_minutes is None else args.cover_minutes
    if not (cover == 0 or cover >= args.minutes) or not math.isfinite(cover):
        raise UsageError(f"--cover-minutes {cover:g}: must be 0 or at least --minutes ({args.minutes:g})")
    robots = [r.strip() for r in args.robots.split(",") if r.strip()]
    bad = [r for r in robots if r not in ROBOTS]
    if bad or not robots:
        raise UsageError(f"--robots: {', '.join(bad) or 'none given'}: choose from {', '.join(ROBOTS)}")
    variants = _variants(args)
    humanoids = "humanoid" in robots
    jobs = [{"arena": a, "agents": n, "seed": s, "minutes": args.minutes, "cover_minutes": cover or None,
             "phone_mhz": args.phone_mhz,
             "particles": method.particle_count(features, args.particles), "policy": pol,
             "deploy_interval": args.deploy_interval,
             "resampler": args.resampler, "features": features, "stop_when_covered": args.stop_when_covered}
            for a in arenas for n in args.agents for pol in policies for _, features, _ in variants
            for s in range(args.first_seed, args.first_seed + args.seeds) if humanoids]
    if "lidar" in robots:  # the LiDAR robot has no phone, policy or method switches: one job per arena, team, seed
        jobs += [{"robot": "lidar", "arena": a, "agents": n, "seed": s, "minutes": args.minutes,
                  "deploy_interval": args.deploy_interval}
                 for a in arenas for n in args.agents for s in range(args.first_seed, args.first_seed + args.seeds)]
    if args.scheduler is not None and not args.scheduler.startswith(("tcp://", "tls://")):
        raise UsageError(f"--scheduler {args.scheduler!r}: expected tcp://HOST:PORT or tls://HOST:PORT")
    from sim.signals import StopOnSignals

    if args.report_only:
        return _report(args, jobs, variants)
    with StopOnSignals() as stop:  # SIGINT/SIGTERM: the running missions stop at their next tick (sim/signals.py)
        try:
            runs = experiment.run_sweep(jobs, args.jobs, progress=not args.no_progress, scheduler=args.scheduler,
                                        stop=stop, runs_dir=args.out / "runs", resume=args.resume)
        except OSError as exc:  # the scheduler did not answer (distributed raises OSError subclasses for that)
            raise LinkError(f"--scheduler {args.scheduler}: {exc}") from None
        if runs:
            rows = experiment.summarise(runs)
            experiment.write_outputs(args.out, runs, rows)
    if stop.interrupted:
        cut = sum(1 for r in runs if r.get("interrupted"))
        wrote = f"wrote {args.out}/runs.json (cut-short runs marked \"interrupted\"), table.*" if runs else \
            "nothing to write"
        print(f"maslam experiment: interrupted by {stop.name}: {len(runs) - cut} of {len(jobs)} runs finished, "
              f"{cut} cut short; {wrote}", file=sys.stderr)
        return stop.exit_code
    _print_tables(args, runs, rows, variants)
    return 0


def _report(args: argparse.Namespace, jobs: list[dict], variants: list[tuple[str, list[str], str]]) -> int:
    """--report-only: the tables of the saved runs, whole blocks only, without starting a cluster."""
    from sim import experiment

    found, missing = experiment.saved_runs(jobs, args.out / "runs")
    runs = experiment.complete_blocks(jobs, found)
    if not runs:
        raise UsageError(f"--report-only: no block (arena, agents, seed) of this sweep is finished in "
                         f"{args.out / 'runs'} ({len(found)} of {len(jobs)} runs saved; same settings as the sweep "
                         "that wrote them?)")
    print(f"maslam experiment: --report-only: {len(found)} of {len(jobs)} runs saved; the tables pool the "
          f"{len(runs)} of them in blocks every variant finished ({len(missing)} runs not run yet: --resume runs "
          "them)", file=sys.stderr)
    rows = experiment.summarise(runs)
    experiment.write_outputs(args.out, runs, rows)
    _print_tables(args, runs, rows, variants)
    return 0


def _print_tables(args: argparse.Namespace, runs: list[dict], rows: list[dict],
                  variants: list[tuple[str, list[str], str]]) -> None:
    from sim import experiment, report

    print(experiment.format_table(rows))
    if args.ablation:
        ablation = experiment.ablation_rows(runs, variants)
        report.write_json(args.out / "ablation.json", ablation)
        text = experiment.format_ablation(ablation)
        report.atomic_write_bytes(args.out / "ablation.md", (text + "\n").encode())
        print("\n" + text)
    print(f"\nwrote {args.out}/table.csv, table.json, runs.json and coverage-*.png"
          + (", ablation.md, ablation.json" if args.ablation else ""))


def _variants(args: argparse.Namespace) -> list[tuple[str, list[str], str]]:
    """(label, features, command line) for each method the sweep compares: the ablation's rungs, the --methods
    list (each with --with/--without), or the one --method."""
    from phone_app import method

    common = _common_command(args)
    if args.ablation:
        rungs = method.ladder()
    else:
        names = [args.method] if args.methods is None else [m.strip() for m in args.methods.split(",") if m.strip()]
        bad = [m for m in names if m not in method.METHODS]
        if bad or not names:
            raise UsageError(f"--methods: {', '.join(bad) or 'none given'}: choose from {', '.join(method.METHODS)}")
        try:
            rungs = [(None, method.resolve(m, args.with_features, args.without_features)) for m in names]
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    out = []
    for name, features in rungs:
        label = name or method.label(features)
        out.append((label, [n for n in method.NAMES if n in features],
                    f"{common} {method.cli_args(features)}"))
    return out


def _common_command(args: argparse.Namespace) -> str:
    """`maslam experiment` with this sweep's scale, less the method (each rung adds its own)."""
    parts = ["maslam experiment", f"--agents {','.join(map(str, args.agents))}", f"--arenas {args.arenas}",
             f"--seeds {args.seeds}", f"--minutes {args.minutes:g}"]
    if args.first_seed:
        parts.append(f"--first-seed {args.first_seed}")
    if args.cover_minutes is not None:
        parts.append(f"--cover-minutes {args.cover_minutes:g}")
    if args.stop_when_covered:
        parts.append("--stop-when-covered")
    return " ".join(parts)
