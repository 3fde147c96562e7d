"""`maslam key PATH`: write a new random mission key (mode 600) for `maslam world` and `maslam robot` --key-file.

Also home of `key_from_args`, how both commands read `--key-file` / `--insecure`: a process that would accept
forged messages must be asked for explicitly, never be what happens when a flag is forgotten.
"""

from __future__ import annotations

import argparse

from bridge.auth import MissionKey
from bridge.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="the key file to create (refused if it exists)")


def key_from_args(args: argparse.Namespace) -> MissionKey | None:
    """The mission key `--key-file` names, or None with `--insecure`; a UsageError (exit 2) for neither or both."""
    if args.key_file and args.insecure:
        raise UsageError("--key-file and --insecure: give one of them")
    if args.insecure:
        return None
    if not args.key_file:
        raise UsageError("no --key-file: messages could be forged by anyone who reaches the endpoints; create a key "
                         "with `maslam key PATH` and give it to the world and every robot, or pass --insecure")
    return MissionKey.from_file(args.key_file)


def run(args: argparse.Namespace) -> int:
    key = MissionKey.generate()
    path = key.write(args.path)
    print(f"wrote mission key {key.key_id.hex()} to {path} (mode 600); give it to the world and every robot "
          "with --key-file")
    return 0
