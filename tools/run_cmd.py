"""`maslam run`: the main job — an emulated robot team, headless, in one process on one virtual clock."""

from __future__ import annotations

import argparse
import contextlib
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
from tools.errors import UsageError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", type=positive_int, default=2, help="number of robots (default 2)")
    parser.add_argument("--arena", default="arena1",
                        help="built-in arena name, a text file, a PNG/JPEG picture, or gen:SEED[:SIZE] for the arena "
                             "`maslam arena generate --seed SEED --size SIZE` writes (default arena1)")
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
    lockstep = parser.add_argument_group("lockstep over processes (docs/speed.md): the same metrics as one process")
    lockstep.add_argument("--procs", type=positive_int, default=1,
                          help="run the robots in N processes (one core each) meeting every 40 ms over Zenoh")
    lockstep.add_argument("--lockstep-listen", default=None, metavar="ENDPOINT",
                          help="--procs: where this process listens for its workers (default tcp/127.0.0.1:0)")
    lockstep.add_argument("--workers-by-hand", action="store_true",
                          help="--procs: start no workers; wait for `maslam worker` processes (other hosts)")
    lockstep.add_argument("--key-file", default=None,
                          help="--workers-by-hand: the mission key (maslam key) the workers are given too")
    lockstep.add_argument("--allow-remote", action="store_true", help="--procs: allow non-loopback endpoints")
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


@contextlib.contextmanager
def _mission(cfg, args: argparse.Namespace):  # noqa: ANN001, ANN202 - MissionConfig -> Mission
    """One process's mission, or (`--procs`) the coordinator's of a lockstep run; closed on the way out."""
    from bridge.auth import MissionKey
    from bridge.zenoh_conf import DEFAULT_LISTEN, EndpointError, check_endpoint
    from sim.mission import Mission

    if args.procs == 1:
        mission = Mission(cfg)
        try:
            yield mission
        finally:
            mission.close()
        return
    from sim import lockstep

    listen = args.lockstep_listen or DEFAULT_LISTEN
    try:
        check_endpoint(listen, allow_remote=args.allow_remote)
    except EndpointError as exc:
        raise UsageError(str(exc)) from None
    if args.workers_by_hand and not args.key_file:
        raise UsageError("--workers-by-hand: give --key-file (the same key file to every `maslam worker`)")
    key = MissionKey.from_file(args.key_file) if args.key_file else MissionKey.generate()
    with lockstep.coordinator(cfg, args.procs, key, listen=listen, allow_remote=args.allow_remote,
                              spawn=not args.workers_by_hand, announce=_announce) as mission:
        yield mission


def _announce(endpoint: str, run: str) -> None:
    print(f"maslam run: waiting for the workers: on each host, maslam worker --connect {endpoint} --run {run} "
          "--proc P --key-file KEY (P = 1..N-1; --listen and --allow-remote for other hosts)", file=sys.stderr,
          flush=True)


def run(args: argparse.Namespace) -> int:
    from sim.report import summary_table
    from sim.signals import StopOnSignals

    if args.robot == "lidar":
        if args.procs > 1:
            raise UsageError("--procs: the humanoids only (the LiDAR robots run in one process)")
        return run_lidar(args)
    cfg, out = mission_from_args(args)
    if args.procs > 1:
        if args.live:
            raise UsageError("--live reads every robot in one process: not with --procs")
        if args.mcap:
            log.warning("--procs: no run.mcap (the recorder reads every robot in one process)")
            args.mcap = False
    cfg.recorder = recorder_from_args(args, out)
    started = time.monotonic()
    # SIGINT/SIGTERM stop the mission at the next tick; it is scored as far as it got, the video is finished and
    # every Zenoh session and socket folder is closed by the normal path below (sim/signals.py).
    try:
        with StopOnSignals() as stop:
            with _mission(cfg, args) as mission:
                metrics = mission.run(progress=not args.no_progress, stop=stop)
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
