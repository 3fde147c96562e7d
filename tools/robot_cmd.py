"""`maslam robot`: one robot (controller, servos, IrDA link, phone app, radio) as its own OS process.

Its body lives in `maslam world`, reached through Zenoh (`--connect`). SIGINT/SIGTERM switch the robot off
cleanly: a BYE to the world, the radio's presence withdrawn, every Zenoh entity and the session closed.
Exit status: 0 after the mission's end or a signal, 1 if the world refused it, never answered, or left.
"""

from __future__ import annotations

import argparse
import logging
import sys

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tools.cli import add_zenoh_arguments, positive_float

    parser.add_argument("--name", required=True, help="robot name (1-64 of A-Z a-z 0-9 _ . -)")
    parser.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                        help="Zenoh endpoint of the world or a router (repeatable)")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on so teammates link directly (default tcp/127.0.0.1:0)")
    add_zenoh_arguments(parser, "everything through the router at --connect")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: the world's)")
    parser.add_argument("--join-timeout", type=positive_float, default=60.0,
                        help="seconds to wait for the world's welcome (default 60)")


def run(args: argparse.Namespace) -> int:
    import zenoh

    from bridge import world_link as wl
    from bridge.zenoh_conf import EndpointError, check_endpoint, open_session
    from sim.robot_proc import JoinError, RobotProcess
    from sim.signals import StopOnSignals
    from tools.cli import UsageError, zenoh_access_from_args
    from tools.key_cmd import key_from_args

    listen = args.listen
    if args.mode == "client":
        if listen:
            raise UsageError("--mode client does not listen (drop --listen)")
        listen = []
    try:
        for endpoint in (listen or []) + args.connect:
            check_endpoint(endpoint, allow_remote=args.allow_remote)
        wl.check_name(args.name)
        wl.check_realm(args.realm)
        if args.lease_ms is not None and args.lease_ms < 100:
            raise EndpointError(f"--lease-ms {args.lease_ms}: at least 100 ms")
    except (EndpointError, wl.WireError) as exc:
        raise UsageError(str(exc)) from None
    key = key_from_args(args)
    access = zenoh_access_from_args(args)
    stopper = StopOnSignals().__enter__()  # SIGINT/SIGTERM: BYE, radio off, sessions closed, exit 130/143
    stop = stopper.event
    try:
        with open_session(listen=listen, connect=args.connect, mode=args.mode,
                          allow_remote=args.allow_remote, lease_ms=args.lease_ms,
                          **access) as session:
            robot = RobotProcess(session, args.name, realm=args.realm, seed=args.seed, stop=stop,
                                 join_timeout_s=args.join_timeout, key=key)
            try:
                print(f"HELLO {args.name} waiting for the world in realm {args.realm}", flush=True)
                welcome = robot.join()
                print(f"JOINED {args.name} robot {welcome.index} {robot.addr}", flush=True)
                if robot.wait_deployed():
                    print(f"DEPLOYED {args.name} at {robot.deployed_at_us / 1e6:.3f} s", flush=True)
                    robot.run()
                robot.finish()
                if robot.world_lost:
                    print(f"maslam robot: error: {args.name}: the world left before the end", file=sys.stderr)
                    return 1
                stats = robot.phone.stats
                if stopper.interrupted:
                    print(f"maslam robot: {args.name} interrupted by {stopper.name}; said BYE to the world",
                          file=sys.stderr, flush=True)
                    return stopper.exit_code
                print(f"DONE {args.name} commands={stats.commands_sent} frames={stats.frames_processed} "
                      f"team_bytes={stats.team_bytes_sent} {robot.auth_summary()}", flush=True)
            except JoinError as exc:
                if stop.is_set():
                    print(f"maslam robot: {args.name} interrupted by {stopper.name} before joining", file=sys.stderr,
                          flush=True)
                    return stopper.exit_code
                print(f"maslam robot: error: {exc}", file=sys.stderr)
                return 1
            finally:
                robot.close()
    except zenoh.ZError as exc:
        print(f"maslam robot: error: cannot open Zenoh to {', '.join(args.connect)}: {exc}", file=sys.stderr)
        return 1
    finally:
        stopper.__exit__()
    return 0
