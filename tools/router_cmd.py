"""`maslam router`: a Zenoh router for robots on other hosts.

No `zenohd` binary is available from the package registries, but a Python session opened in router mode routes
for peers and clients attached to it. It prints its real locator first (port 0 resolved) so scripts can read it,
then runs until SIGINT or SIGTERM and closes the session.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

import zenoh

from bridge.zenoh_conf import DEFAULT_LISTEN, EndpointError, check_endpoint, listening_locators, open_session

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT",
        help=f"Zenoh endpoint to listen on (repeatable; default {DEFAULT_LISTEN})",
    )
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="another router to link with (repeatable)")
    parser.add_argument("--allow-remote", action="store_true",
                        help="allow non-loopback endpoints (the default refuses them)")
    from tools.cli import add_zenoh_access_arguments

    add_zenoh_access_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from tools.cli import zenoh_access_from_args
    from tools.errors import UsageError

    listen = args.listen or [DEFAULT_LISTEN]
    try:
        for endpoint in listen + args.connect:
            check_endpoint(endpoint, allow_remote=args.allow_remote)
        access = zenoh_access_from_args(args)
    except EndpointError as exc:
        raise UsageError(str(exc)) from None
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _serve(listen, args, stop, access)
    except zenoh.ZError as exc:
        print(f"maslam router: error: cannot open a router on {', '.join(listen)}: {exc}", file=sys.stderr)
        return 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _serve(listen: list[str], args: argparse.Namespace, stop: threading.Event, access: dict) -> int:
    with open_session(listen=listen, connect=args.connect, mode="router", allow_remote=args.allow_remote,
                      **access) as s:
        for locator in listening_locators(s):
            print(locator, flush=True)
        log.info("router %s running", s.info.zid())
        while not stop.wait(0.2):
            pass
    return 0
