"""`maslam run`: the main job — an emulated robot team, headless, in one process on one virtual clock."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from phone_app.budget import PHONE_MHZ
from phone_app.localization import PARTICLES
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
    parser.add_argument("--arena", default="arena1", help="built-in arena name or a text/PNG file (default arena1)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/<arena>-<N>r-s<seed>)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-video", action="store_true", help="do not write map.mp4 of the maps being built")
    add_mission_arguments(parser)


def mission_from_args(args: argparse.Namespace, folder_suffix: str = ""):
    """The arena, the run folder (created) and the MissionConfig the mission options describe: shared by
    `maslam run` and `maslam world`, so both read the options the same way. Bad input is a UsageError."""
    from sim.mission import MissionConfig
    from world.arena import ArenaFormatError, load_arena

    try:
        arena = load_arena(args.arena)
    except ArenaFormatError as exc:
        raise UsageError(str(exc)) from None
    out = args.out or Path("runs") / f"{arena.name}-{args.agents}r-s{args.seed}{folder_suffix}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create run folder {out}: {exc}") from None
    cfg = MissionConfig(
        arena=arena, agents=args.agents, minutes=args.minutes, seed=args.seed, phone_mhz=args.phone_mhz,
        particles=args.particles, policy=args.policy, deploy_interval_s=args.deploy_interval,
        resampler=args.resampler, video_path=None if args.no_video else out / "map.mp4",
        features=features_from_args(args), stop_when_covered=args.stop_when_covered,
    )
    return cfg, out


def run(args: argparse.Namespace) -> int:
    from sim.mission import Mission
    from sim.report import summary_table

    cfg, out = mission_from_args(args)
    started = time.monotonic()
    mission = Mission(cfg)
    try:
        metrics = mission.run(progress=not args.no_progress)
    finally:
        mission.close()
    metrics["wall_seconds"] = round(time.monotonic() - started, 3)
    mission.write_outputs(out, metrics)
    print(summary_table(metrics))
    files = ["metrics.json", "map.png", "coverage.png"] + ([] if args.no_video else ["map.mp4"])
    print(f"\nwrote {', '.join(str(out / f) for f in files)}")
    return 0
