"""The `maslam` command.

Subcommands live in their own modules and are imported only when used (like python-can's backend table), so a
broken or heavy subsystem cannot stop `maslam --help` or any other subcommand from working. Each module exposes
`add_arguments(parser)` and `run(args) -> int`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from contextlib import contextmanager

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
    parser.add_argument("--tls", nargs=3, metavar=("CA", "CERT", "KEY"), default=None,
                        help="PEM files for tls/HOST:PORT endpoints: the CA, this process's certificate and key "
                             "(mutual TLS: peers without a CA-signed certificate cannot connect; docs/security.md)")
    parser.add_argument("--insecure", action="store_true",
                        help="run without a key: anyone who can reach the endpoints can forge messages")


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
