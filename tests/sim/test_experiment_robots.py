"""`maslam experiment --robots humanoid,lidar`: both robot kinds, same arenas, seeds and scoring, in one table."""

from __future__ import annotations

import json
import subprocess
import sys


def test_humanoids_and_lidar_robots_in_one_table(tmp_path):
    out = tmp_path / "exp"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "experiment", "--robots", "humanoid,lidar",
                           "--agents", "1", "--arenas", "arena3", "--seeds", "1", "--minutes", "0.1", "--jobs", "1",
                           "--no-progress", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((out / "table.json").read_text())
    assert sorted(r["method"] for r in rows) == ["lidar", "maslam"]
    assert all(r["arena"] == "arena3" and r["agents"] == 1 and r["runs"] == 1 for r in rows)
    runs = json.loads((out / "runs.json").read_text())
    assert sorted(r.get("robot", "humanoid") for r in runs) == ["humanoid", "lidar"]
    lidar = next(r for r in rows if r["method"] == "lidar")
    assert lidar["accuracy"] > lidar["blank_map"] and lidar["mean_pose_error_m"] < 0.1
    table = proc.stdout.splitlines()
    assert any(line.split()[0] == "lidar" for line in table[2:]) and any(line.split()[0] == "maslam"
                                                                         for line in table[2:])


def test_an_unknown_robot_kind_is_a_usage_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "experiment", "--robots", "humanoid,wheelie",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--robots: wheelie" in proc.stderr and "Traceback" not in proc.stderr
