"""The dissertation's LiDAR robots as a team in the humanoids' world: deployed from the start cell, scored alike."""

from __future__ import annotations

import json

import numpy as np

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


def _colour_mask(img, colour):
    return np.all(img == np.array(colour, np.uint8), axis=2)


def test_map_picture_shows_each_robots_scan_walls_bearing_and_map():
    from sim import report

    arena = load_arena("arena3")
    mission = LidarMission(arena, agents=2, minutes=0.3, seed=2, deploy_interval_s=2.0)
    mission.run()
    views = mission.map_views()
    img = report.render_maps(arena, views)
    panel_w = arena.cols * report.CELL_PX
    for i, view in enumerate(views):
        panel = img[:, i * (panel_w + 8):i * (panel_w + 8) + panel_w]
        scan = _colour_mask(panel, report.SCAN_COLOUR)
        # the scan's returns are drawn where they are: every return's pixel is scan-coloured (or under a wall line)
        pts = [report._to_px(arena, x, y) for x, y in view["scan"]]
        drawn = [scan[py, px] or _colour_mask(panel, report.WALL_COLOUR)[py, px] for px, py in pts
                 if 0 <= px < panel_w and 0 <= py < panel.shape[0]]
        assert len(drawn) > 100 and np.mean(drawn) > 0.95
        assert _colour_mask(panel, report.WALL_COLOUR).sum() > 50, "own line landmarks"
        assert len(view["walls"]) > 0
        # the map's cells in the robot's colour, and the estimated bearing arrow
        colour = np.array(report.ROBOT_COLOURS[i], float)
        assert (np.abs(panel.astype(float) - colour * 1.0).sum(axis=2) < 120).sum() > 200, "own map cells"
        assert _colour_mask(panel, (255, 170, 60)).sum() > 5, "bearing arrow"
    # the same views without the LiDAR layers: no scan- or wall-coloured pixel at all (they come from the layers)
    bare = report.render_maps(arena, [{k: v for k, v in view.items() if k not in ("scan", "walls", "team_walls")}
                                      for view in views])
    assert not _colour_mask(bare, report.SCAN_COLOUR).any() and not _colour_mask(bare, report.WALL_COLOUR).any()


def test_maslam_run_robot_lidar_writes_a_video_of_the_window(tmp_path):
    import av

    out = tmp_path / "run"
    assert main(["run", "--robot", "lidar", "--agents", "2", "--arena", "arena3", "--minutes", "0.1",
                 "--deploy-interval", "2", "--no-progress", "--out", str(out)]) == 0
    with av.open(str(out / "map.mp4")) as video:
        frames = [f.to_ndarray(format="bgr24") for f in video.decode(video=0)]
    assert len(frames) == 6  # one per simulated second
    last = frames[-1]
    # H.264 shifts colours a little: a reddish scan dot is one with far more red than green and blue
    red = (last[:, :, 2].astype(int) - np.maximum(last[:, :, 0], last[:, :, 1]).astype(int)) > 120
    assert red.sum() > 50
