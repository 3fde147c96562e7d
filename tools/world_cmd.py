"""`maslam world`: the shared simulated world as its own OS process, for robots run by `maslam robot`.

It prints the endpoints it really listens on (port 0 resolved) one per line, waits for the first robot, runs the
mission in wall time, and writes metrics.json, map.png and coverage.png like `maslam run`. SIGINT/SIGTERM end the
mission early (it is scored as far as it got) and close every Zenoh entity and the session.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tools.cli import add_mission_arguments, add_record_arguments, add_zenoh_arguments, positive_float, positive_int

    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint robots connect to (repeatable; required in peer mode), e.g. "
                             "tcp/127.0.0.1:7447 or unixsock-stream/PATH")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="also connect to this endpoint (a `maslam router`; repeatable)")
    add_zenoh_arguments(parser, "attach to a router given with --connect")
    parser.add_argument("--arena", default="arena1", help="built-in arena name, a text/PNG file or gen:SEED[:SIZE] "
                        "(a generated arena; default arena1)")
    parser.add_argument("--agents", type=positive_int, default=2, help="robots expected (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--join-timeout", type=positive_float, default=60.0,
                        help="seconds to wait for the first robot (default 60)")
    parser.add_argument("--frames", choices=("raw", "png"), default="raw",
                        help="camera frame encoding: raw (76 KB, no CPU) or png (~1/3 smaller; default raw)")
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/<arena>-<N>r-s<seed>-world)")
    parser.add_argument("--no-video", action="store_true", help="do not write map.mp4")
    add_mission_arguments(parser)  # --minutes (wall time here), --phone-mhz, --particles, --policy, --deploy-interval
    add_record_arguments(parser, paced=False)  # --mcap, --live, --port (docs/foxglove.md)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from bridge import world_link as wl
    from bridge.zenoh_conf import EndpointError, check_endpoint, listening_locators, open_session
    from sim.report import summary_table, write_json
    from sim.signals import StopOnSignals
    from sim.world_proc import NoRobotError, World, WorldOptions
    from tools.cli import UsageError, mission_from_args, recorder_from_args, zenoh_access_from_args
    from tools.key_cmd import key_from_args

    try:
        for endpoint in args.listen + args.connect:
            check_endpoint(endpoint, allow_remote=args.allow_remote)
        wl.check_realm(args.realm)
        if args.lease_ms is not None and args.lease_ms < 100:
            raise EndpointError(f"--lease-ms {args.lease_ms}: at least 100 ms")
    except (EndpointError, wl.WireError) as exc:
        raise UsageError(str(exc)) from None
    if args.mode == "client" and (not args.connect or args.listen):
        raise UsageError("--mode client attaches to a router (--connect ENDPOINT) and does not listen")
    if args.mode == "peer" and not args.listen:
        raise UsageError("--listen ENDPOINT is required (where robots connect), e.g. --listen tcp/127.0.0.1:7447")
    if args.agents > 254:
        raise UsageError(f"--agents {args.agents}: at most 254 robots")
    if (args.particles or 0) > 65535 or args.phone_mhz > 4_000_000:
        raise UsageError(f"--particles {args.particles} / --phone-mhz {args.phone_mhz}: too large for the world link")
    key = key_from_args(args)
    access = zenoh_access_from_args(args)
    cfg, out = mission_from_args(args, "-world")
    cfg.recorder = recorder_from_args(args, out, world=True)
    options = WorldOptions(realm=args.realm, frame_encoding=wl.FrameEncoding.PNG if args.frames == "png"
                           else wl.FrameEncoding.RAW, join_timeout_s=args.join_timeout, key=key)
    stopper = StopOnSignals().__enter__()  # SIGINT/SIGTERM: end the mission at the next tick (sim/signals.py)
    stop = stopper.event
    started = time.monotonic()
    try:
        with open_session(listen=args.listen, connect=args.connect, mode=args.mode,
                          allow_remote=args.allow_remote, lease_ms=args.lease_ms,
                          **access) as session:
            for locator in listening_locators(session):
                print(locator, flush=True)
            world = World(cfg, session, options, stop)
            try:
                metrics = world.run()
                if metrics is None:
                    print("stopped before any robot joined: nothing to score", flush=True)
                    return stopper.exit_code
                metrics["wall_seconds"] = round(time.monotonic() - started, 3)
                if stopper.interrupted:
                    metrics["interrupted"] = True
                world.write_outputs(out, metrics)
                # Beside metrics.json, whose keys are `maslam run`'s: what the link dropped (forgeries included).
                write_json(out / "world_link.json", world.link_counters())
            finally:
                world.close()
            if cfg.recorder is not None:
                cfg.recorder.close()  # complete: run.mcap under its name
    except zenoh.ZError as exc:
        where = ", ".join(args.listen + args.connect)
        print(f"maslam world: error: cannot open Zenoh on {where}: {exc}", file=sys.stderr)
        return 1
    except NoRobotError as exc:
        print(f"maslam world: error: {exc}", file=sys.stderr)
        return 1
    finally:
        stopper.__exit__()
        if cfg.recorder is not None:
            cfg.recorder.abandon()  # no-op after close(); otherwise no file that looks like a whole recording
    files = ["metrics.json", "map.png", "coverage.png"] + ([] if args.no_video else ["map.mp4"]) \
        + (["run.mcap"] if args.mcap else [])
    if stopper.interrupted:
        print(f"maslam world: interrupted by {stopper.name} at {metrics['sim_seconds']:g} of "
              f"{args.minutes * 60:g} s; wrote {', '.join(files)} (interrupted) in {out}", file=sys.stderr, flush=True)
        return stopper.exit_code
    print(summary_table(metrics))
    print(f"\nwrote {', '.join(str(out / f) for f in files)}", flush=True)
    return 0
