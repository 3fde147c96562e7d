"""`maslam run`: the main job — an emulated robot team, headless, in one process on one virtual clock."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from sim.assembly import LINKS
from tools.arena_cmd import cell_px_number
from tools.cli import (
    add_mission_arguments,
    add_record_arguments,
    mission_from_args,
    positive_int,
    probability,
    recorder_from_args,
)

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", type=positive_int, default=2, help="number of robots (default 2)")
    parser.add_argument("--arena", default="arena1",
                        help="built-in arena name, a text file or a PNG/JPEG picture (default arena1)")
    parser.add_argument("--cell-px", type=cell_px_number, default=None,
                        help="PNG/JPEG arena: pixels per cell side (default: found from the picture)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/<arena>-<N>r-s<seed>)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-video", action="store_true", help="do not write map.mp4 of the maps being built")
    parser.add_argument("--links", choices=LINKS, default="memory",
                        help="the phone-controller IrDA wire: in-process bytes (default) or a real pty per robot")
    parser.add_argument("--robot", choices=("humanoid", "lidar"), default="humanoid",
                        help="robot kind: the paper's humanoids (default) or the dissertation's LiDAR robots")
    parser.add_argument("--explore", choices=("frontier", "wall", "random"), default="frontier",
                        help="LiDAR robots: the paper's frontier rule (default), wall tracking or a random walk")
    faults = parser.add_argument_group("faults (docs/faults.md): seeded, so the same seed still gives the same run")
    faults.add_argument("--irda-ber", type=probability, default=0.0, metavar="P",
                        help="bit error rate on the phone <-> controller infrared wire, e.g. 1e-3")
    faults.add_argument("--irda-burst", type=probability, default=0.0, metavar="P",
                        help="probability per byte that a burst of 2-16 garbage bytes starts on the infrared wire")
    faults.add_argument("--radio-loss", type=probability, default=0.0, metavar="P",
                        help="probability that a Bluetooth baseband packet is lost (and retransmitted), e.g. 0.3")
    add_mission_arguments(parser)
    add_record_arguments(parser)


def run_lidar(args: argparse.Namespace) -> int:
    """The dissertation's robots in the same arena and score (no camera or phone: no recording)."""
    from lidar_app.explore import Strategy
    from lidar_app.robot import LidarRobotConfig
    from sim.lidar_mission import LidarMission
    from sim.report import summary_table

    cfg, out = mission_from_args(args, "-lidar")
    started = time.monotonic()
    mission = LidarMission(cfg.arena, cfg.agents, cfg.minutes, cfg.seed, cfg.deploy_interval_s,
                           LidarRobotConfig(explore=Strategy(args.explore)), video_path=cfg.video_path)
    metrics = mission.run(progress=not args.no_progress)
    metrics["wall_seconds"] = round(time.monotonic() - started, 3)
    mission.write_outputs(out, metrics)
    print(summary_table(metrics))
    files = ("metrics.json", "map.png", "coverage.png") + (("map.mp4",) if mission.has_video else ())
    print(f"\nwrote {', '.join(str(out / f) for f in files)}")
    return 0


def run(args: argparse.Namespace) -> int:
    from sim.mission import Mission
    from sim.report import summary_table
    from sim.signals import StopOnSignals

    if args.robot == "lidar":
        return run_lidar(args)
    cfg, out = mission_from_args(args)
    cfg.recorder = recorder_from_args(args, out)
    started = time.monotonic()
    # SIGINT/SIGTERM stop the mission at the next tick; it is scored as far as it got, the video is finished and
    # every Zenoh session and socket folder is closed by the normal path below (sim/signals.py).
    try:
        with StopOnSignals() as stop:
            mission = Mission(cfg)
            try:
                metrics = mission.run(progress=not args.no_progress, stop=stop)
            finally:
                mission.close()
            metrics["wall_seconds"] = round(time.monotonic() - started, 3)
            mission.write_outputs(out, metrics)
    except BaseException:
        if cfg.recorder is not None:
            cfg.recorder.abandon()
        raise
    if cfg.recorder is not None:
        cfg.recorder.close()
    files = ["metrics.json", "map.png", "coverage.png"] + ([] if args.no_video or not mission.has_video else
                                                          ["map.mp4"]) \
        + (["run.mcap"] if args.mcap else []) + ["map_*.pgm/.yaml", "traj_*.tum"]
    if stop.interrupted:
        print(f"maslam run: interrupted by {stop.name} at {metrics['sim_seconds']:g} of {cfg.minutes * 60:g} "
              f"simulated s; wrote {', '.join(files)} (interrupted) in {out}", file=sys.stderr)
        return stop.exit_code
    print(summary_table(metrics))
    print(f"\nwrote {', '.join(str(out / f) for f in files)}")
    return 0
