"""`maslam run`: the main job — an emulated robot team, headless, in one process on one virtual clock."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from phone_app.budget import PHONE_MHZ
from phone_app.localization import PARTICLES
from sim.assembly import LINKS
from tools.arena_cmd import cell_px_number
from tools.cli import UsageError

log = logging.getLogger(__name__)


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {value}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text!r}")
    return value


def add_mission_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by `run` and `experiment`."""
    parser.add_argument("--minutes", type=positive_float, default=5.0, help="simulated minutes (default 5)")
    parser.add_argument("--phone-mhz", type=positive_float, default=float(PHONE_MHZ),
                        help=f"phone CPU clock in MHz for the ARM9 cycle budget (default {PHONE_MHZ})")
    parser.add_argument("--particles", type=positive_int, default=PARTICLES,
                        help=f"particles per robot (default {PARTICLES})")
    parser.add_argument("--policy", choices=("paper", "coordinated"), default="paper",
                        help="frontier target policy (default: the paper's rule)")
    parser.add_argument("--resampler", choices=("select", "systematic"), default="select",
                        help="particle resampling: the paper's select-with-replacement (default) or N_eff-gated "
                             "systematic (more robust: docs/perception.md)")
    parser.add_argument("--deploy-interval", type=positive_float, default=5.0,
                        help="seconds between robots entering from the start cell (default 5)")
    add_method_arguments(parser)


def add_method_arguments(parser: argparse.ArgumentParser) -> None:
    """--method and its feature switches (phone_app.method), shared by run, experiment and world."""
    from phone_app import method

    parser.add_argument("--method", choices=method.METHODS, default=method.MASLAM,
                        help="paper: the paper's pipeline only; maslam (default): with every beyond-paper feature")
    parser.add_argument("--with", dest="with_features", action="append", default=[], metavar="FEATURE",
                        choices=method.LADDER,
                        help=f"add a feature to --method (repeatable): {', '.join(method.LADDER)}")
    parser.add_argument("--without", dest="without_features", action="append", default=[], metavar="FEATURE",
                        choices=method.LADDER, help="remove a feature from --method (repeatable)")
    parser.add_argument("--stop-when-covered", action="store_true",
                        help="the paper's protocol: stop at 100 %% coverage or at --minutes, whichever is first")


def features_from_args(args: argparse.Namespace) -> frozenset[str]:
    from phone_app import method

    try:
        return method.resolve(args.method, args.with_features, args.without_features)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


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


# run.mcap costs less than 25 % of a run's wall time (docs/foxglove.md has the measurement), so it is on by default
MCAP_BY_DEFAULT = True


def port_number(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number 0..65535 (0 = any free port), got {value}")
    return value


def add_record_arguments(parser: argparse.ArgumentParser, paced: bool = True) -> None:
    """Foxglove outputs: the recorded run.mcap and the live WebSocket view (docs/foxglove.md). `paced` False: the
    run keeps the wall clock anyway (`maslam world`), so there is no --live-speed."""
    parser.add_argument("--mcap", action=argparse.BooleanOptionalAction, default=MCAP_BY_DEFAULT,
                        help=f"write run.mcap for Foxglove (default {'on' if MCAP_BY_DEFAULT else 'off'})")
    parser.add_argument("--live", action="store_true",
                        help="serve the run live to Foxglove over WebSocket on localhost"
                             + (", paced to real time" if paced else ""))
    parser.add_argument("--port", type=port_number, default=8765, help="live WebSocket port (default 8765)")
    if paced:
        parser.add_argument("--live-speed", type=positive_float, default=1.0,
                            help="live: simulated seconds per wall second (default 1)")


def recorder_from_args(args: argparse.Namespace, out: Path, world: bool = False):
    """The RunRecorder (WorldRecorder for `maslam world`) the options ask for, or None. A port that cannot be bound
    is a UsageError."""
    if not (args.mcap or args.live):
        return None
    from sim.record import RecorderError, RunRecorder, WorldRecorder

    try:
        recorder = (WorldRecorder if world else RunRecorder)(
            out / "run.mcap" if args.mcap else None, args.port if args.live else None,
            getattr(args, "live_speed", 1.0))
    except RecorderError as exc:
        raise UsageError(str(exc)) from None
    if recorder.port is not None:
        print(f"Foxglove live view: ws://127.0.0.1:{recorder.port}", flush=True)
    return recorder


def probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability, got {text!r}") from None
    if not 0.0 <= value <= 0.95:
        raise argparse.ArgumentTypeError(f"expected a probability 0..0.95, got {text!r}")
    return value


def mission_from_args(args: argparse.Namespace, folder_suffix: str = ""):
    """The arena, the run folder (created) and the MissionConfig the mission options describe: shared by
    `maslam run` and `maslam world`, so both read the options the same way. Bad input is a UsageError."""
    from sim.mission import MissionConfig
    from world.arena import ArenaFormatError, load_arena

    try:
        arena = load_arena(args.arena, getattr(args, "cell_px", None))
    except ArenaFormatError as exc:
        raise UsageError(str(exc)) from None
    out = args.out or Path("runs") / f"{arena.name}-{args.agents}r-s{args.seed}{folder_suffix}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create run folder {out}: {exc}") from None
    faults = None
    if getattr(args, "irda_ber", 0) or getattr(args, "irda_burst", 0) or getattr(args, "radio_loss", 0):
        from sim.assembly import LinkFaults

        try:
            faults = LinkFaults(args.irda_ber, args.irda_burst, args.radio_loss)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    cfg = MissionConfig(
        arena=arena, agents=args.agents, minutes=args.minutes, seed=args.seed, phone_mhz=args.phone_mhz,
        particles=args.particles, policy=args.policy, deploy_interval_s=args.deploy_interval,
        resampler=args.resampler, video_path=None if args.no_video else out / "map.mp4", faults=faults,
        links=getattr(args, "links", "memory"), features=features_from_args(args),
        stop_when_covered=args.stop_when_covered,
    )
    return cfg, out


def run_lidar(args: argparse.Namespace) -> int:
    """The dissertation's robots in the same arena and score (no camera, phone or radio: no video or recording)."""
    from lidar_app.explore import Strategy
    from lidar_app.robot import LidarRobotConfig
    from sim.lidar_mission import LidarMission
    from sim.report import summary_table

    cfg, out = mission_from_args(args, "-lidar")
    started = time.monotonic()
    mission = LidarMission(cfg.arena, cfg.agents, cfg.minutes, cfg.seed, cfg.deploy_interval_s,
                           LidarRobotConfig(explore=Strategy(args.explore)))
    metrics = mission.run(progress=not args.no_progress)
    metrics["wall_seconds"] = round(time.monotonic() - started, 3)
    mission.write_outputs(out, metrics)
    print(summary_table(metrics))
    print(f"\nwrote {', '.join(str(out / f) for f in ('metrics.json', 'map.png', 'coverage.png'))}")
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
