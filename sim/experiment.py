"""A sweep of missions (agents x arenas x policies x seeds) and its summary in the form of the paper's Table 1.

Each run is an independent single-process mission (deterministic by its seed); runs go to Dask workers (spawned
processes: Zenoh sessions do not survive a fork). The summary gives mean ± 95 % confidence interval (Student t)
of accuracy, blank-map score, coverage and time to cover, plus T50/T90, overlap rate, path length per robot and
team message bytes, with the paper's numbers beside ours.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import logging
import math
import time
from pathlib import Path

from tqdm import tqdm

from sim import report

SCHEDULER_TIMEOUT_S = 30  # how long to wait for an existing Dask scheduler to answer

# two-sided 95 % Student t quantiles for n-1 degrees of freedom
_T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228,
        15: 2.131, 20: 2.086, 30: 2.042}


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (0 for a single value)."""
    n = len(values)
    if n == 0:
        return (math.nan, math.nan)
    mean = sum(values) / n
    if n == 1:
        return (mean, 0.0)
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    dof = n - 1
    t = _T95.get(dof) or _T95[max(k for k in _T95 if k <= dof)]
    return (mean, t * math.sqrt(var / n))


def first_time(curve: list[list[float]], level: float) -> float | None:
    for t, c in curve:
        if c >= level - 1e-9:
            return t
    return None


def one_run(job: dict) -> dict | None:
    """Run one mission in a worker (imports here: the worker is a fresh interpreter)."""
    import time

    from sim.mission import Mission, MissionConfig
    from sim.signals import worker_stop
    from world.arena_gen import load_arena_spec

    stop = worker_stop()
    if stop is not None and stop.is_set():
        return None  # the sweep was interrupted before this job started: nothing to run
    arena = load_arena_spec(job["arena"])
    if job.get("robot") == "lidar":
        return _lidar_run(job, arena)
    features = job.get("features")
    cfg = MissionConfig(arena=arena, agents=job["agents"], minutes=job["minutes"], seed=job["seed"],
                        phone_mhz=job["phone_mhz"], particles=job["particles"], policy=job["policy"],
                        deploy_interval_s=job["deploy_interval"], resampler=job["resampler"],
                        cover_minutes=job.get("cover_minutes"),
                        features=None if features is None else frozenset(features),
                        stop_when_covered=job.get("stop_when_covered", False))
    started = time.monotonic()
    mission = Mission(cfg)
    try:
        metrics = mission.run(stop=stop)
    finally:
        mission.close()
    metrics["wall_seconds"] = round(time.monotonic() - started, 3)
    metrics["arena_arg"] = job["arena"]
    return metrics


def _lidar_run(job: dict, arena) -> dict:  # noqa: ANN001 - world.arena.Arena
    """A team of the dissertation's LiDAR robots on the same arena, seed and clock (sim.lidar_mission)."""
    from lidar_app.explore import Strategy
    from lidar_app.robot import LidarRobotConfig
    from sim.lidar_mission import LidarMission

    started = time.monotonic()
    config = LidarRobotConfig(explore=Strategy(job.get("explore", Strategy.FRONTIER.value)))
    metrics = LidarMission(arena, job["agents"], job["minutes"], job["seed"], job["deploy_interval"], config).run()
    metrics["wall_seconds"] = round(time.monotonic() - started, 3)
    metrics["arena_arg"] = job["arena"]
    return metrics


def _reached(ms: list[dict], level: float) -> list[float]:
    """The times the runs reached `level` coverage within their minutes; runs that never did are left out (and
    counted by the caller), never entered as the time limit."""
    times = [first_time(m["coverage_curve"], level) for m in ms]
    return [t for t, m in zip(times, ms, strict=True) if t is not None and t <= m["sim_seconds"]]


WRONG_KEYS = ("wrong_cells", "false_touching", "false_alone", "missed_obstacles")


def variant(m: dict) -> str:
    """A run's method and policy as one label (the table's first column)."""
    method = m.get("method", "maslam")
    policy = m.get("policy", "paper")
    return method if policy == "paper" else f"{method} {policy}"


def summarise(runs: list[dict]) -> list[dict]:
    cells: dict[tuple[str, str, int, str], list[dict]] = {}
    order: dict[str, int] = {}  # methods in the order they were run (the ablation's rung order)
    for m in runs:
        meth = m.get("method", "maslam")
        order.setdefault(meth, len(order))
        cells.setdefault((meth, m.get("policy", "paper"), m["agents"], m["arena"]), []).append(m)
    rows = []
    for (meth, policy, agents, arena), ms in sorted(cells.items(), key=lambda kv: (kv[0][3], kv[0][2],
                                                                                   order[kv[0][0]], kv[0][1])):
        horizon = [m.get("cover_horizon_s", m["sim_seconds"]) for m in ms]
        ttc = [m["time_to_cover_s"] if m["time_to_cover_s"] is not None else h
               for m, h in zip(ms, horizon, strict=True)]
        t50, t90 = _reached(ms, 0.5), _reached(ms, 0.9)
        overlap = [sum(r["coverage"] for r in m["per_robot"]) - m["coverage"] for m in ms]
        path = [sum(r.get("path_length_m", 0.0) for r in m["per_robot"]) / max(1, len(m["per_robot"])) for m in ms]
        traffic = [sum(r["team_bytes_sent"] for r in m["per_robot"]) / max(1, len(m["per_robot"])) / m["sim_seconds"]
                   for m in ms]
        paper = report.PAPER_TABLE1.get((agents, arena))
        row = {"method": meth, "policy": policy, "variant": variant(ms[0]), "agents": agents, "arena": arena,
               "runs": len(ms)}
        for key, vals in (("accuracy", [m["accuracy_score"] for m in ms]),
                          ("blank_map", [m["blank_map_score"] for m in ms]),
                          ("coverage", [m["coverage"] for m in ms]), ("time_to_cover_s", ttc), ("t50_s", t50),
                          ("t90_s", t90), ("overlap", overlap), ("path_m_per_robot", path),
                          *((k, [m.get(k, 0) for m in ms]) for k in WRONG_KEYS),
                          ("team_bytes_per_s_per_robot", traffic),
                          ("mean_pose_error_m", [_mean([r["mean_pose_error_m"] for r in m["per_robot"]]) for m in ms])):
            row[key], row[key + "_ci95"] = mean_ci([float(v) for v in vals])
        row["t50_runs"], row["t90_runs"] = len(t50), len(t90)
        row["covered_runs"] = sum(1 for m in ms if m["time_to_cover_s"] is not None)
        row["covered_in_time_runs"] = sum(1 for m in ms if _in_time(m))
        row["cover_horizon_s"] = max(horizon)
        row["paper_accuracy"] = paper[0] if paper else None
        row["paper_coverage"] = paper[1] if paper else None
        row["paper_time_s"] = paper[2] if paper else None
        rows.append(row)
    _add_time_against_one_robot(rows, cells)
    return rows


def _in_time(m: dict) -> bool:
    return m["time_to_cover_s"] is not None and m["time_to_cover_s"] <= m["sim_seconds"]


def _add_time_against_one_robot(rows: list[dict], cells: dict[tuple[str, str, int, str], list[dict]]) -> None:
    """A team's time to cover over one robot's: the sum of the team's times over the sum of one robot's, on the
    seeds where both covered, and how many seeds paired. A run that did not cover has no time to compare, and a
    mean over different seeds would mix easy runs with hard ones. None where nothing pairs. `time_vs_one_robot`
    pairs runs that covered within the cover horizon; `time_vs_one_robot_in_time` only those that covered within
    --minutes, which leaves out every slow run of one robot."""
    for row in rows:
        alone = {m["seed"]: m for m in cells.get((row["method"], row["policy"], 1, row["arena"]), [])}
        team = {m["seed"]: m for m in cells[(row["method"], row["policy"], row["agents"], row["arena"])]}
        for key, ok in (("", lambda m: m["time_to_cover_s"] is not None), ("_in_time", _in_time)):
            pairs = [(alone[s]["time_to_cover_s"], t["time_to_cover_s"]) for s, t in team.items()
                     if ok(t) and s in alone and ok(alone[s])]
            row["paired_runs" + key] = len(pairs)
            row["time_vs_one_robot" + key] = (round(sum(t for _, t in pairs) / sum(a for a, _ in pairs), 3)
                                              if pairs and row["agents"] != 1 else None)


def _mean(values: list) -> float:
    vals = [v for v in values if v is not None]
    return sum(vals) / len(vals) if vals else math.nan


def _ratio(row: dict, key: str) -> str:
    value = row.get("time_vs_one_robot" + key)
    return "" if value is None else f"{value:.2f} ({row['paired_runs' + key]})"


def _reached_text(row: dict, key: str) -> str:
    """Mean time over the runs that reached the level, with how many did; "not reached" when none did."""
    n = row[key + "_runs"]
    return "not reached" if n == 0 else f"{row[key + '_s']:.0f} ({n}/{row['runs']})"


def _wrong_text(row: dict) -> str:
    return (f"{row['wrong_cells']:.1f} ± {row['wrong_cells_ci95']:.1f} ({row['false_touching']:.1f}/"
            f"{row['false_alone']:.1f}/{row['missed_obstacles']:.1f})")


def format_table(rows: list[dict]) -> str:
    horizon = max((r.get("cover_horizon_s", 0) for r in rows), default=0)
    head = ("method", "agents", "arena", "accuracy", "blank", "wrong (fat/alone/missed)", "coverage %",
            f"time to cover s (<= {horizon:.0f} s)",
            "T50 s", "T90 s", "overlap", "bytes/s/robot", "vs 1 robot", "vs 1 robot in time", "paper acc",
            "paper cov %", "paper time")
    lines = [head]
    for r in rows:
        lines.append((
            r["variant"], str(r["agents"]), r["arena"], f"{r['accuracy']:.1f} ± {r['accuracy_ci95']:.1f}",
            f"{r['blank_map']:.0f}", _wrong_text(r),
            f"{100 * r['coverage']:.1f} ± {100 * r['coverage_ci95']:.1f}",
            f"{r['time_to_cover_s']:.0f} ± {r['time_to_cover_s_ci95']:.0f} ({r['covered_runs']}/{r['runs']}, "
            f"{r['covered_in_time_runs']} in time)",
            _reached_text(r, "t50"), _reached_text(r, "t90"), f"{r['overlap']:.2f}",
            f"{r['team_bytes_per_s_per_robot']:.0f}",
            _ratio(r, ""), _ratio(r, "_in_time"),
            "" if r["paper_accuracy"] is None else str(r["paper_accuracy"]),
            "" if r["paper_coverage"] is None else f"{100 * r['paper_coverage']:.2f}",
            "" if r["paper_time_s"] is None else "5:00",
        ))
    widths = [max(len(line[i]) for line in lines) for i in range(len(head))]
    out = ["  ".join(c.rjust(widths[i]) for i, c in enumerate(line)) for line in lines]
    out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)


def job_cost(job: dict) -> int:
    """A run's expected cost, for ordering a sweep: deployed robots times the simulated seconds it may run (the
    cover horizon included), in whole seconds. Only the order matters, not the unit."""
    minutes = max(job["minutes"], job.get("cover_minutes") or 0)
    return int(job["agents"] * minutes * 60)


def job_key(job: dict) -> str:
    """A finished run's file name under `runs/`: the job's settings hashed, so the same job finds it again."""
    text = json.dumps(job, sort_keys=True, default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _saved_run(path: Path, job: dict) -> dict | None:
    """A run finished by an earlier sweep of the same job, or None (absent, unreadable or another job's)."""
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(saved, dict) or saved.get("job") != json.loads(json.dumps(job, default=list)):
        return None
    metrics = saved.get("metrics")
    return metrics if isinstance(metrics, dict) and not metrics.get("interrupted") else None


def run_sweep(jobs: list[dict], workers: int, progress: bool = True, scheduler: str | None = None,
              stop=None, runs_dir: Path | None = None,  # noqa: ANN001 - stop: threading.Event-like
              resume: bool = False) -> list[dict]:
    """Every job's metrics, sorted by arena, agents, policy and seed (the order jobs finish in does not matter).

    The runs go through Dask distributed, the cluster engine the field uses, not a scheduler of our own. With no
    `scheduler`, an embedded local cluster: `workers` single-threaded worker processes (spawned, so no Zenoh
    session crosses a fork), on loopback, with mutual TLS under certificates made for this sweep, so no other
    process on the host can submit work to it (a Dask scheduler runs whatever it is sent). With `scheduler`
    (`tcp://HOST:8786` or `tls://...`), an existing cluster whose workers have maslam installed; its security
    comes from the Dask configuration (docs/team.md). Each run is deterministic by its seed, so either way the
    results are the same. With `stop` set, every worker is told to stop (`sim.signals.stop_worker`): a running
    mission ends at its next tick and returns interrupted metrics, a job not started returns None at once.

    With `runs_dir`, each run is written there (`<job_key>.json`, atomically) the moment it finishes, so a sweep of
    hours that is killed keeps what it did; with `resume`, jobs whose finished run is there already are not run
    again (an interrupted run is run again). Resuming is the user's call: the files do not know the code version.
    """
    from distributed import Client, LocalCluster, as_completed
    from distributed.security import Security

    from sim.signals import reset_worker, stop_worker

    # Dask configures its own loggers at INFO; a sweep stays as quiet as the rest of maslam unless asked (-v).
    logging.getLogger("distributed").setLevel(logging.getLogger().getEffectiveLevel())
    runs: list[dict] = []
    todo = jobs
    if runs_dir is not None:
        runs_dir.mkdir(parents=True, exist_ok=True)
        if resume:
            found, todo = saved_runs(jobs, runs_dir)
            runs = [m for _, m in found]
    with contextlib.ExitStack() as stack:
        if scheduler is None:
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1", protocol="tls",
                security=Security.temporary(), dashboard_address=None, worker_dashboard_address=None,
                # the scheduler's HTTP endpoint (health, metrics) is up even without a dashboard, by default on
                # 8787: a second sweep on the host then warned and moved. Any free loopback port, no dashboard.
                scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                # CRITICAL, not ERROR: when a sweep is interrupted the scheduler may close before a worker's next
                # heartbeat, which Dask logs as an ERROR with a traceback on the user's terminal; a run's own
                # failure still reaches us through its future.
                silence_logs=logging.CRITICAL))
            client = stack.enter_context(Client(cluster))
        else:
            client = stack.enter_context(Client(scheduler, timeout=SCHEDULER_TIMEOUT_S))
        client.run(reset_worker)  # an existing cluster's workers may carry the stop of an earlier sweep
        # Longest first: a 4-robot run left for last would run alone on one core while the others idle. Submitted
        # in that order (the first ones start as soon as they arrive) and with that priority (Dask runs higher
        # priorities first among those queued). The order runs start in changes no result (each has its seed).
        todo = sorted(todo, key=job_cost, reverse=True)
        futures = [client.submit(one_run, job, pure=False, priority=job_cost(job)) for job in todo]
        job_of = {fut.key: job for fut, job in zip(futures, todo, strict=True)}
        finished = as_completed(futures)
        told = False
        with tqdm(total=len(jobs), initial=len(jobs) - len(todo), unit="run", disable=not progress,
                  desc="experiment") as bar:
            while not finished.is_empty():
                if not finished.has_ready():
                    time.sleep(0.1)
                for fut in finished.next_batch(block=False) if finished.has_ready() else []:
                    if fut.cancelled():
                        continue
                    if told and fut.status == "error":
                        continue  # a worker that a Ctrl-C reached died with its mission: nothing to score
                    result = fut.result()
                    if result is not None:
                        runs.append(result)
                        bar.update(1)
                        if runs_dir is not None:
                            job = job_of[fut.key]
                            report.write_json(runs_dir / f"{job_key(job)}.json", {"job": job, "metrics": result})
                if stop is not None and stop.is_set() and not told:
                    told = True  # running missions end at their next tick, queued ones return None at once
                    client.run(stop_worker)
    return sort_runs(jobs, runs)


def sort_runs(jobs: list[dict], runs: list[dict]) -> list[dict]:
    """The runs by arena, agents, policy, method in the order the jobs list them (the ablation's rungs), seed."""
    rank: dict[tuple, int] = {}
    for job in jobs:
        rank.setdefault(tuple(job.get("features") or ()), len(rank))
    return sorted(runs, key=lambda m: (m["arena"], m["agents"], m["policy"],
                                       rank.get(tuple(m.get("features", ())), 0), m["seed"]))


def saved_runs(jobs: list[dict], runs_dir: Path) -> tuple[list[tuple[dict, dict]], list[dict]]:
    """(job, metrics) for each job an earlier sweep finished into `runs_dir`, and the jobs it did not."""
    found, missing = [], []
    for job in jobs:
        saved = _saved_run(runs_dir / f"{job_key(job)}.json", job)
        if saved is None:
            missing.append(job)
        else:
            found.append((job, saved))
    return found, missing


def _block(job: dict) -> tuple:
    return (job["arena"], job["agents"], job["seed"])


def complete_blocks(jobs: list[dict], found: list[tuple[dict, dict]]) -> list[dict]:
    """The finished runs of the blocks (one arena, team size and seed) that every compared variant finished: each
    method, policy and robot kind of the sweep.

    Why: a sweep stopped part way has run some variants on missions others have not reached; pooling those would
    compare the rungs of an ablation on different arenas and seeds. Kept whole blocks compare like with like."""
    wanted: dict[tuple, int] = {}
    for job in jobs:
        wanted[_block(job)] = wanted.get(_block(job), 0) + 1
    done: dict[tuple, list[dict]] = {}
    for job, metrics in found:
        done.setdefault(_block(job), []).append(metrics)
    return sort_runs(jobs, [m for block, ms in done.items() if len(ms) == wanted[block] for m in ms])


def write_outputs(out: Path, runs: list[dict], rows: list[dict]) -> None:
    """runs.json, table.json, table.csv and one coverage-versus-time PNG per arena, agent count (and method and
    policy, when several are compared)."""
    report.write_json(out / "runs.json", runs)
    report.write_json(out / "table.json", rows)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
    writer.writeheader()
    writer.writerows(rows)
    report.atomic_write_bytes(out / "table.csv", buf.getvalue().encode())
    methods = list(dict.fromkeys(m.get("method", "maslam") for m in runs))
    pols = sorted({m.get("policy", "paper") for m in runs})
    for arena in sorted({m["arena"] for m in runs}):
        for agents in sorted({m["agents"] for m in runs}):
            for meth in methods:
                for pol in pols:
                    curves = {f"seed {m['seed']}": [tuple(p) for p in m["coverage_curve"]] for m in runs
                              if m["arena"] == arena and m["agents"] == agents and m["policy"] == pol
                              and m.get("method", "maslam") == meth}
                    if not curves:
                        continue
                    parts = ([meth] if len(methods) > 1 else []) + ([pol] if len(pols) > 1 else [])
                    suffix = "".join(f"-{p}" for p in parts)
                    report.write_png(out / f"coverage-{arena}-{agents}r{suffix}.png", report.coverage_plot(
                        curves, f"coverage vs time, {agents} robot(s), {arena}, {meth}, {pol} policy"))


def ablation_rows(runs: list[dict], rungs: list[tuple[str, list[str], str]]) -> list[dict]:
    """One row per rung (label, features, the command line that reproduces it), pooled over every arena and seed
    it ran: mean ± 95 % CI of accuracy (and accuracy minus the blank-map score, which differs between arenas),
    wrong cells and their split, coverage, time to cover (a run that did not cover counts as its horizon) and
    pose error."""
    rows = []
    for name, features, command in rungs:
        ms = [m for m in runs if sorted(m.get("features", [])) == sorted(features)]
        if not ms:
            continue
        ttc = [m["time_to_cover_s"] if m["time_to_cover_s"] is not None else m.get("cover_horizon_s",
                                                                                   m["sim_seconds"]) for m in ms]
        row = {"rung": name, "runs": len(ms), "command": command,
               "covered_runs": sum(1 for m in ms if m["time_to_cover_s"] is not None)}
        for key, vals in (("accuracy", [m["accuracy_score"] for m in ms]),
                          ("over_blank", [m["accuracy_score"] - m["blank_map_score"] for m in ms]),
                          *((k, [m.get(k, 0) for m in ms]) for k in WRONG_KEYS),
                          ("coverage", [m["coverage"] for m in ms]), ("time_to_cover_s", ttc),
                          ("mean_pose_error_m", [_mean([r["mean_pose_error_m"] for r in m["per_robot"]])
                                                 for m in ms])):
            row[key], row[key + "_ci95"] = mean_ci([float(v) for v in vals])
        rows.append(row)
    return rows


def format_ablation(rows: list[dict]) -> str:
    """The ablation table as Markdown (it goes into docs/perception.md as printed)."""
    lines = ["| rung | runs | accuracy | over blank | wrong cells (fat / alone / missed) | coverage % | "
             "time to cover s (covered) | pose error m |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['rung']} | {r['runs']} | {r['accuracy']:.1f} ± {r['accuracy_ci95']:.1f} | "
            f"{r['over_blank']:+.1f} ± {r['over_blank_ci95']:.1f} | {r['wrong_cells']:.1f} ± "
            f"{r['wrong_cells_ci95']:.1f} ({r['false_touching']:.1f} / {r['false_alone']:.1f} / "
            f"{r['missed_obstacles']:.1f}) | {100 * r['coverage']:.1f} ± {100 * r['coverage_ci95']:.1f} | "
            f"{r['time_to_cover_s']:.0f} ± {r['time_to_cover_s_ci95']:.0f} ({r['covered_runs']}/{r['runs']}) | "
            f"{r['mean_pose_error_m']:.2f} ± {r['mean_pose_error_m_ci95']:.2f} |")
    lines.append("")
    lines += [f"- {r['rung']}: `{r['command']}`" for r in rows]
    return "\n".join(lines)
