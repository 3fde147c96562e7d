"""The dissertation's LiDAR robots as a team in the humanoids' world: deployed from the start cell, scored alike."""

from __future__ import annotations

import json

from sim.lidar_mission import LidarMission
from tools.cli import main
from world.arena import load_arena


def test_two_lidar_robots_deploy_in_turn_localise_and_are_scored_like_the_humanoids():
    arena = load_arena("arena3")
    a = LidarMission(arena, agents=2, minutes=0.5, seed=4, deploy_interval_s=3.0).run()
    b = LidarMission(arena, agents=2, minutes=0.5, seed=4, deploy_interval_s=3.0).run()
    assert a == b, "the same seed gives the same metrics"
    assert a != LidarMission(arena, agents=2, minutes=0.5, seed=5, deploy_interval_s=3.0).run()
    first, second = a["per_robot"]
    assert first["deployed_at_s"] == 0.0 and second["deployed_at_s"] >= 3.0, "sequential deployment"
    for robot in (first, second):
        assert robot["mean_pose_error_m"] < 0.1 and robot["walls"] > 0 and robot["path_length_m"] > 0.5, robot
    pose = sum(r["mean_pose_error_m"] for r in a["per_robot"])
    dead = sum(r["dead_reckoning_error_m"] for r in a["per_robot"])
    assert pose < dead, "the team localises better than its encoders alone"
    assert a["accuracy_score"] > a["blank_map_score"] and a["coverage"] > 0
    assert a["robot"] == "lidar" and a["agents"] == 2 and len(a["coverage_curve"]) == 30


def test_maslam_run_robot_lidar_writes_the_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--robot", "lidar", "--agents", "1", "--arena", "arena2", "--minutes", "0.2",
                 "--no-progress", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["robot"] == "lidar" and metrics["explore"] == "frontier"
    assert (out / "map.png").stat().st_size > 1000 and (out / "coverage.png").exists()
    assert "LiDAR robot(s)" in capsys.readouterr().out
