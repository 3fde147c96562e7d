"""The `maslam` command.

Subcommands live in their own modules and are imported only when used (like python-can's backend table), so a
broken or heavy subsystem cannot stop `maslam --help` or any other subcommand from working. Each module exposes
`add_arguments(parser)` and `run(args) -> int`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import math
import sys
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

from tools.errors import MaslamError, UsageError, error_line, exit_code

# name -> (module, one-line help)
__all__ = ["SUBCOMMANDS", "UsageError", "main"]

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("tools.run_cmd", "run an emulated robot team headless in a simulated arena (the main job)"),
    "experiment": ("tools.experiment_cmd", "agents x arenas x seeds, scored in the form of the paper's Table 1"),
    "controller": ("tools.controller_cmd", "serve one emulated controller and its 18 AX-12A servos on a pty/port"),
    "motion": ("tools.motion_cmd", "inspect motion files (project format, RoboPlus .mtn, Motion512)"),
    "robot": ("tools.robot_cmd", "run one robot as its own process, linked to the world through Zenoh"),
    "world": ("tools.world_cmd", "run the shared simulated world as its own process"),
    "router": ("tools.router_cmd", "run a Zenoh router for robots on other hosts"),
    "ports": ("tools.ports_cmd", "list serial ports, USB adapters and running emulators"),
    "deploy": ("tools.deploy_cmd", "flash-like deploy of a motion set or servo configuration"),
    "conformance": ("tools.conformance_cmd", "Dynamixel Protocol 1.0 conformance checks against any port"),
    "arena": ("tools.arena_cmd", "check, convert and show arena files"),
    "worker": ("tools.worker_cmd", "one process of a lockstep run (`maslam run --procs N`), on this host or another"),
    "key": ("tools.key_cmd", "write a new mission key file for `maslam world` and `maslam robot` (--key-file)"),
}


@contextmanager


def progress_bar(total: int, desc: str, disabled: bool):
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="block", disable=True if disabled else None, file=sys.stderr,
               leave=False)
    try:
        yield bar.update
    finally:
        bar.close()


def add_zenoh_arguments(parser: argparse.ArgumentParser, client_help: str) -> None:
    """The Zenoh options `maslam world` and `maslam robot` share (endpoints are each command's own)."""
    parser.add_argument("--mode", choices=("peer", "client"), default="peer",
                        help=f"Zenoh mode (client: {client_help})")
    parser.add_argument("--allow-remote", action="store_true", help="allow non-loopback endpoints")
    parser.add_argument("--lease-ms", type=int, default=None,
                        help="Zenoh lease: how soon others notice this process frozen or cut off (default 10000)")
    parser.add_argument("--realm", default="maslam", help="mission name on the Zenoh network (default maslam)")
    parser.add_argument("--key-file", default=None, metavar="PATH",
                        help="the mission key (`maslam key PATH` writes one; mode 600): every world-link and radio "
                             "message is authenticated with it (docs/security.md)")
    parser.add_argument("--insecure", action="store_true",
                        help="run without a key: anyone who can reach the endpoints can forge messages")
    add_zenoh_access_arguments(parser)


def add_zenoh_access_arguments(parser: argparse.ArgumentParser) -> None:
    """Who may open a Zenoh link to this process at all (TLS certificates, user/password): world, robot, router."""
    parser.add_argument("--tls", nargs=3, metavar=("CA", "CERT", "KEY"), default=None,
                        help="PEM files for tls/HOST:PORT endpoints: the CA, this process's certificate and key "
                             "(mutual TLS: peers without a CA-signed certificate cannot connect; docs/security.md)")
    parser.add_argument("--login", default=None, metavar="FILE",
                        help="Zenoh user/password: a mode-600 file with this process's USER:PASSWORD line")
    parser.add_argument("--users", default=None, metavar="FILE",
                        help="Zenoh user/password: a mode-600 file of the USER:PASSWORD lines this process admits "
                             "(needs --login); peers presenting none of them are refused at the handshake")


def zenoh_access_from_args(args: argparse.Namespace) -> dict:
    """`tls=` and `login=` for `bridge.zenoh_conf.open_session`, from the options above (bad files: exit 2)."""
    from bridge.zenoh_conf import Login, TlsFiles

    login = Login.from_files(args.login, args.users) if args.login or args.users else None
    return {"tls": TlsFiles(*args.tls) if args.tls else None, "login": login}


# -- options several subcommands share (each imports what it needs only when called) -------------------------------


def number_type(convert: Callable[[str], float], ok: Callable[[float], bool], expected: str) -> Callable[[str], float]:
    """An argparse type: `convert(text)` that `ok` accepts, or one line "expected EXPECTED, got TEXT"."""

    def parse(text: str) -> float:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    parse.__name__ = expected  # what argparse names in "invalid ... value"
    return parse


positive_int = number_type(int, lambda v: v >= 1, "a whole number >= 1")
positive_float = number_type(float, lambda v: 0 < v < math.inf, "a positive finite number")
port_number = number_type(int, lambda v: 0 <= v <= 65535, "a port number 0..65535 (0 = any free port)")
probability = number_type(float, lambda v: 0.0 <= v <= 0.95, "a probability 0..0.95")


def int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected numbers >= 1, got {text!r}")
    return values


def add_mission_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by `run`, `world` and `experiment`."""
    from phone_app.budget import PHONE_MHZ
    from phone_app.localization import MORE_PARTICLES, PARTICLES

    parser.add_argument("--minutes", type=positive_float, default=5.0, help="simulated minutes (default 5)")
    parser.add_argument("--phone-mhz", type=positive_float, default=float(PHONE_MHZ),
                        help=f"phone CPU clock in MHz for the ARM9 cycle budget (default {PHONE_MHZ})")
    parser.add_argument("--particles", type=positive_int, default=None,
                        help=f"particles per robot (default: the method's, {MORE_PARTICLES} with more-particles, the "
                             f"paper's {PARTICLES} without)")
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
                        help="paper: the paper's pipeline only; maslam (default): with every beyond-paper feature "
                             f"but those off by default ({', '.join(sorted(method.OFF_BY_DEFAULT))})")
    parser.add_argument("--with", dest="with_features", action="append", default=[], metavar="FEATURE",
                        choices=method.NAMES,
                        help=f"add a feature to --method (repeatable): {', '.join(method.NAMES)}")
    parser.add_argument("--without", dest="without_features", action="append", default=[], metavar="FEATURE",
                        choices=method.NAMES, help="remove a feature from --method (repeatable)")
    parser.add_argument("--stop-when-covered", action="store_true",
                        help="the paper's protocol: stop at 100 %% coverage or at --minutes, whichever is first")


def features_from_args(args: argparse.Namespace) -> frozenset[str]:
    from phone_app import method

    try:
        return method.resolve(args.method, args.with_features, args.without_features)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


# run.mcap costs less than 25 % of a run's wall time (docs/foxglove.md has the measurement), so it is on by default
MCAP_BY_DEFAULT = True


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


def mission_from_args(args: argparse.Namespace, folder_suffix: str = ""):
    """The arena, the run folder (created) and the MissionConfig the mission options describe: shared by
    `maslam run` and `maslam world`, so both read the options the same way. Bad input is a UsageError."""
    from sim.mission import MissionConfig
    from world.arena import ArenaFormatError, load_arena
    from world.arena_gen import GENERATED_PREFIX, load_arena_spec

    try:
        if args.arena.startswith(GENERATED_PREFIX) and getattr(args, "cell_px", None) is None:
            arena = load_arena_spec(args.arena)
        else:
            arena = load_arena(args.arena, getattr(args, "cell_px", None))
    except (ArenaFormatError, ValueError) as exc:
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


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    parser = argparse.ArgumentParser(prog="maslam", description="maslam: emulated multi-agent humanoid SLAM")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers = {}
    for name, (_module, help_text) in SUBCOMMANDS.items():
        subparsers[name] = sub.add_parser(name, help=help_text, description=help_text)
    return parser, subparsers


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, subparsers = build_parser()
    # Parse only the command name first so that only the chosen module is imported.
    command = next((a for a in argv if not a.startswith("-")), None)
    if command in SUBCOMMANDS:
        module_name = SUBCOMMANDS[command][0]
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                parser.error(f"subcommand {command!r} is not available in this build")
            raise
        module.add_arguments(subparsers[command])
        subparsers[command].set_defaults(_module=module)
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "_module", None):
        parser.print_help()
        return 2
    try:
        return int(args._module.run(args) or 0)
    except MaslamError as exc:
        print(error_line(args.command, exc), file=sys.stderr)
        return exit_code(exc)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
