"""`maslam experiment`: the Table 1 layout, policies compared side by side, CSV/JSON/PNG outputs, bad arguments."""

import csv
import json
import subprocess
import sys

import pytest

from sim.experiment import mean_ci, summarise


def test_mean_ci_uses_student_t():
    mean, half = mean_ci([1.0, 2.0, 3.0])
    assert mean == 2.0
    assert half == pytest.approx(4.303 * 1.0 / 3 ** 0.5, rel=1e-3)
    assert mean_ci([5.0]) == (5.0, 0.0)


def run_metrics(policy, agents, seed, accuracy, ttc):
    return {"policy": policy, "agents": agents, "arena": "arena1", "seed": seed, "accuracy_score": accuracy,
            "blank_map_score": 228, "coverage": 1.0 if ttc else 0.5, "time_to_cover_s": ttc, "sim_seconds": 300.0,
            "coverage_curve": [[10.0, 0.5], [ttc or 300.0, 1.0 if ttc else 0.5]],
            "per_robot": [{"coverage": 1.0, "path_length_m": 10.0, "team_bytes_sent": 3000,
                           "mean_pose_error_m": 0.1}] * agents}


def test_summary_keeps_policies_apart():
    runs = [run_metrics("paper", 2, s, 240 + s, 100.0 + s) for s in range(3)]
    runs += [run_metrics("coordinated", 2, s, 230, None) for s in range(3)]
    rows = summarise(runs)
    assert [(r["policy"], r["agents"]) for r in rows] == [("coordinated", 2), ("paper", 2)]
    paper = rows[1]
    assert paper["accuracy"] == 241.0 and paper["covered_runs"] == 3 and paper["time_to_cover_s"] == 101.0
    assert rows[0]["covered_runs"] == 0 and rows[0]["time_to_cover_s"] == 300.0  # not covered: the full time


def test_team_time_against_one_robot_pairs_seeds_where_both_covered():
    runs = [run_metrics("paper", 1, 0, 240, 200.0), run_metrics("paper", 1, 1, 240, None),
            run_metrics("paper", 1, 2, 240, 100.0)]
    runs += [run_metrics("paper", 2, 0, 240, 120.0), run_metrics("paper", 2, 1, 240, 50.0),
             run_metrics("paper", 2, 2, 240, None)]
    runs += [run_metrics("coordinated", 2, 0, 240, 90.0)]  # no one-robot run of this policy: nothing to pair
    rows = {(r["policy"], r["agents"]): r for r in summarise(runs)}
    two = rows[("paper", 2)]
    assert two["paired_runs"] == 1 and two["time_vs_one_robot"] == 0.6  # seed 0 only: 120 / 200
    assert rows[("paper", 1)]["time_vs_one_robot"] is None
    assert rows[("coordinated", 2)]["paired_runs"] == 0 and rows[("coordinated", 2)]["time_vs_one_robot"] is None


def test_experiment_compares_policies_and_writes_every_output(tmp_path):
    out = tmp_path / "exp"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "experiment", "--agents", "1", "--arenas", "arena3",
                           "--seeds", "1", "--minutes", "0.2", "--policies", "paper,coordinated", "--jobs", "1",
                           "--no-progress", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((out / "table.csv").open()))
    assert sorted(r["policy"] for r in rows) == ["coordinated", "paper"]
    runs = json.loads((out / "runs.json").read_text())
    assert sorted(m["policy"] for m in runs) == ["coordinated", "paper"]
    assert (out / "coverage-arena3-1r-paper.png").stat().st_size > 0
    assert (out / "coverage-arena3-1r-coordinated.png").stat().st_size > 0
    assert "coordinated" in proc.stdout and "paper acc" in proc.stdout
    # every finished run was also written on its own, with the job that made it, as it finished
    saved = [json.loads(f.read_text()) for f in sorted((out / "runs").glob("*.json"))]
    assert sorted(s["job"]["policy"] for s in saved) == ["coordinated", "paper"]
    assert sorted(s["metrics"]["accuracy_score"] for s in saved) == sorted(m["accuracy_score"] for m in runs)
    # --resume takes a saved run instead of running its job again (the marked score shows which one was used)
    paper_file = next(f for f in (out / "runs").glob("*.json") if json.loads(f.read_text())["job"]["policy"] == "paper")
    marked = json.loads(paper_file.read_text())
    marked["metrics"]["accuracy_score"] = -999
    paper_file.write_text(json.dumps(marked))
    args = [sys.executable, "-m", "tools.cli", "experiment", "--agents", "1", "--arenas", "arena3", "--seeds", "1",
            "--minutes", "0.2", "--policies", "paper,coordinated", "--jobs", "1", "--no-progress", "--out", str(out)]
    resumed = subprocess.run(args + ["--resume"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    scores = {m["policy"]: m["accuracy_score"] for m in json.loads((out / "runs.json").read_text())}
    assert scores["paper"] == -999
    assert scores["coordinated"] == next(m["accuracy_score"] for m in runs if m["policy"] == "coordinated")
    # --report-only runs nothing: the tables come from the saved files (the marked score again) ...
    (out / "runs.json").unlink()
    report = subprocess.run(args + ["--report-only"], capture_output=True, text=True, timeout=120)
    assert report.returncode == 0, report.stderr
    assert "2 of 2 runs saved" in report.stderr
    assert {m["policy"]: m["accuracy_score"] for m in json.loads((out / "runs.json").read_text())} == scores
    # ... and a block one of the compared policies has not finished is not pooled: here the only block
    paper_file.unlink()
    partial = subprocess.run(args + ["--report-only"], capture_output=True, text=True, timeout=120)
    assert partial.returncode == 2 and "1 of 2 runs saved" in partial.stderr and "Traceback" not in partial.stderr


def test_a_partial_sweep_pools_only_the_blocks_every_method_finished(tmp_path):
    """Two methods over two seeds, one run missing: the seed-1 block drops out whole, so both methods are compared
    on seed 0 alone, not one on two seeds and the other on one."""
    from sim import report
    from sim.experiment import complete_blocks, job_key, saved_runs

    jobs = [{"arena": "arena1", "agents": 2, "seed": s, "policy": "paper", "features": f}
            for f in ([], ["faces"]) for s in (0, 1)]
    for job in jobs[:3]:  # the second method's seed 1 never finished
        report.write_json(tmp_path / f"{job_key(job)}.json", {"job": job, "metrics": {
            "arena": "arena1", "agents": 2, "seed": job["seed"], "policy": "paper", "features": job["features"]}})
    (tmp_path / f"{job_key(jobs[1])}.json").write_text("{not json")  # a damaged file counts as not finished
    found, missing = saved_runs(jobs, tmp_path)
    assert [j["seed"] for j, _ in found] == [0, 0] and missing == [jobs[1], jobs[3]]
    assert [(m["seed"], m["features"]) for m in complete_blocks(jobs, found)] == [(0, []), (0, ["faces"])]


def test_unknown_policy_is_a_usage_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "experiment", "--policies", "paper,greedy",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "greedy" in proc.stderr


def test_times_past_the_minutes_pair_too_and_the_in_time_ratio_keeps_only_quick_runs():
    def late(agents, seed, ttc):
        m = run_metrics("paper", agents, seed, 240, ttc)
        m["cover_horizon_s"] = 600.0
        return m

    runs = [late(1, 0, 200.0), late(1, 1, 450.0), late(1, 2, None), late(2, 0, 150.0), late(2, 1, 180.0),
            late(2, 2, 250.0)]
    rows = {r["agents"]: r for r in summarise(runs)}
    one, two = rows[1], rows[2]
    assert one["covered_runs"] == 2 and one["covered_in_time_runs"] == 1 and one["cover_horizon_s"] == 600.0
    assert one["time_to_cover_s"] == pytest.approx((200 + 450 + 600) / 3)  # not covered: the horizon
    assert two["paired_runs"] == 2 and two["time_vs_one_robot"] == round(330 / 650, 3)  # seeds 0 and 1
    assert two["paired_runs_in_time"] == 1 and two["time_vs_one_robot_in_time"] == 0.75  # seed 0 only: 150 / 200


def test_cover_minutes_below_minutes_is_a_usage_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "experiment", "--minutes", "5", "--cover-minutes", "3",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "--cover-minutes 3" in proc.stderr


def test_methods_stay_apart_and_t50_t90_never_reached_are_not_the_time_limit():
    from sim.experiment import format_table

    runs = [dict(run_metrics("paper", 2, s, 240, None), method="paper", features=[],
                 coverage_curve=[[10.0, 0.2], [300.0, 0.4]]) for s in range(2)]
    runs += [dict(run_metrics("paper", 2, s, 250, 100.0), method="maslam", features=["faces"]) for s in range(2)]
    rows = summarise(runs)
    assert [r["method"] for r in rows] == ["paper", "maslam"]  # in the order run, not alphabetical
    paper = rows[0]
    assert paper["t50_runs"] == 0 and paper["t90_runs"] == 0
    assert rows[1]["t50_runs"] == 2 and rows[1]["t50_s"] == 10.0
    text = format_table(rows)
    assert "not reached" in text and "10 (2/2)" in text


def test_ablation_rows_pool_every_arena_per_rung_and_print_its_command():
    from sim.experiment import ablation_rows, format_ablation

    def m(features, acc, arena, ttc):
        out = dict(run_metrics("paper", 2, 0, acc, ttc), features=features, arena=arena, wrong_cells=(256 - acc) // 2,
                   false_touching=1, false_alone=0, missed_obstacles=(256 - acc) // 2 - 1)
        return out

    runs = [m([], 200, "arena1", None), m([], 210, "gen16-s1", None), m(["faces"], 240, "arena1", 100.0),
            m(["faces"], 250, "gen16-s1", 120.0)]
    rungs = [("paper", [], "maslam experiment --method paper"),
             ("+faces", ["faces"], "maslam experiment --method paper --with faces")]
    rows = ablation_rows(runs, rungs)
    assert [r["rung"] for r in rows] == ["paper", "+faces"] and [r["runs"] for r in rows] == [2, 2]
    assert rows[0]["accuracy"] == 205.0 and rows[1]["time_to_cover_s"] == 110.0 and rows[0]["covered_runs"] == 0
    assert rows[0]["time_to_cover_s"] == 300.0  # not covered: the horizon
    assert rows[1]["wrong_cells"] == (8 + 3) / 2
    text = format_ablation(rows)
    assert "`maslam experiment --method paper --with faces`" in text
    assert sum(line.startswith("| ") for line in text.splitlines()) == 3  # the head and one row per rung


def test_a_sweep_takes_no_fixed_port_so_two_sweeps_on_a_host_stay_quiet(tmp_path):
    """The embedded cluster's scheduler serves HTTP on a free loopback port, not Dask's default 8787: with 8787
    taken (here, or by another sweep), a sweep prints nothing about ports."""
    import socket

    holder = socket.socket()
    try:
        holder.bind(("127.0.0.1", 8787))
        holder.listen()
    except OSError:
        pass  # already taken by something else on the host: the same situation
    try:
        proc = subprocess.run([sys.executable, "-m", "tools.cli", "experiment", "--agents", "1", "--arenas", "arena3",
                               "--seeds", "1", "--minutes", "0.05", "--jobs", "1", "--no-progress",
                               "--out", str(tmp_path / "exp")], capture_output=True, text=True, timeout=300)
    finally:
        holder.close()
    assert proc.returncode == 0, proc.stderr
    assert "already in use" not in proc.stderr and proc.stderr.strip() == "", proc.stderr
