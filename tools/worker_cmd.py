"""`maslam worker`: one process of a lockstep run (`maslam run --procs N`), on this host or another.

`maslam run --procs N` starts its workers itself; start them by hand (with `--workers-by-hand` on the run) to put
them on other hosts: each connects to the endpoint the run prints and runs the robots it is given (sim/lockstep.py).
"""

from __future__ import annotations

import argparse

from bridge.zenoh_conf import DEFAULT_LISTEN, EndpointError, check_endpoint
from tools.cli import positive_int


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", required=True, metavar="ENDPOINT", help="the run's endpoint (it prints it)")
    parser.add_argument("--run", required=True, help="the run's name (it prints it)")
    parser.add_argument("--proc", type=positive_int, required=True, help="this worker's number, 1..N-1")
    parser.add_argument("--key-file", required=True, help="the run's mission key (maslam key)")
    parser.add_argument("--listen", default=DEFAULT_LISTEN, metavar="ENDPOINT",
                        help=f"where this worker's robots' radio sessions listen (default {DEFAULT_LISTEN}); on "
                             "another host an address the other processes reach, with --allow-remote")
    parser.add_argument("--allow-remote", action="store_true", help="allow non-loopback endpoints")


def run(args: argparse.Namespace) -> int:
    from bridge.auth import MissionKey
    from sim.lockstep import serve
    from tools.errors import UsageError

    try:
        for endpoint in (args.connect, args.listen):
            check_endpoint(endpoint, allow_remote=args.allow_remote)
    except EndpointError as exc:
        raise UsageError(str(exc)) from None
    return serve(args.connect, args.run, args.proc, MissionKey.from_file(args.key_file), listen=args.listen,
                 allow_remote=args.allow_remote)
