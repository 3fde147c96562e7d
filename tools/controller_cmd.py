"""`maslam controller`: one emulated controller board and its 18 AX-12A servos, served on a pty or a port.

The first line of standard output is the pty's path (flushed at once) so a script or test can start the process
and open the port. The server runs in wall time until SIGINT/SIGTERM. With `--state DIR` the flash (servo EEPROMs,
the deployed motion set) lives in DIR: servo EEPROM changes are committed after the host packet that made them.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys

from bridge.discovery import announce_emulator, withdraw_emulator
from bridge.ports import PtyEnd, open_pty, open_serial
from firmware_emu import board
from firmware_emu.bus import BusFaults, LocalBusPort, ServoBus
from firmware_emu.controller import Controller
from firmware_emu.load_guard import LoadGuard
from firmware_emu.motion.model import MotionFormatError
from firmware_emu.motion.playback import DEFAULT_TICK_US
from tools.errors import UsageError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--pty", action="store_true", help="serve on a new pty and print its path first (default)")
    where.add_argument("--port", metavar="PATH|URL", help="serve on an existing serial port or pyserial URL")
    parser.add_argument("--state", metavar="DIR", help="keep the flash (servo EEPROM, motion set) in DIR")
    parser.add_argument("--motions", metavar="FILE", help="motion set to boot with when flash holds none")
    parser.add_argument("--servos", type=int, default=18, help="number of servos, IDs 1..N (default 18)")
    parser.add_argument("--tick-us", type=int, default=DEFAULT_TICK_US,
                        help=f"controller tick in microseconds (default {DEFAULT_TICK_US})")
    parser.add_argument("--bad-checksum", choices=("reply", "silent"), default="reply",
                        help="answer a bad-checksum instruction with error bit 4 (default) or stay silent")
    parser.add_argument("--bulk-read", choices=("ignore", "mx"), default="ignore",
                        help="BULK READ: ignore like an AX bus (default) or answer like an MX bus")
    parser.add_argument("--timing", action="store_true",
                        help="pace Dynamixel replies by Return Delay Time and 1 Mbps wire time")
    parser.add_argument("--no-guard", action="store_true", help="do not poll loads (pure servo bus traffic)")
    parser.add_argument("--alarm-policy", choices=("torque_off", "reduced"), default="torque_off")
    parser.add_argument("--fault", action="append", default=[], choices=("wrong_checksum", "echo",
                        "reply_to_broadcast", "stray_byte"), help="deliberately misbehave (conformance testing)")


def run(args: argparse.Namespace) -> int:
    if args.servos < 1 or args.servos > 253:
        raise UsageError(f"--servos {args.servos}: must be 1..253")
    if args.tick_us < 1000:
        raise UsageError(f"--tick-us {args.tick_us}: must be at least 1000")
    faults = BusFaults(**{name: True for name in args.fault})
    servobus = ServoBus.humanoid(args.servos, bad_checksum=args.bad_checksum, bulk_read=args.bulk_read,
                                 faults=faults)
    try:
        motion_set = board.load_boot_motion_set(args.motions)
    except MotionFormatError as exc:
        raise UsageError(f"--motions {args.motions}: {exc}") from exc
    keeper = None
    if args.port:
        try:
            host = open_serial(args.port)
        except Exception as exc:  # pyserial raises SerialException/ValueError/OSError for a bad path or URL
            raise UsageError(f"--port {args.port}: {exc}") from exc
        fd = host.fileno()
        path = args.port
    else:
        master, path = open_pty()
        host = PtyEnd(master, path, "controller", drop_when_full=True)  # a UART: a client that stops reading
        # loses replies (counted), it never stops the controller
        fd = master
        keeper = os.open(path, os.O_RDWR | os.O_NOCTTY)  # holds the slave open: no EIO/hangup between clients
    if args.timing:
        host = board.PacedStream(host, servobus)
    guard = LoadGuard(servo_ids=tuple(range(1, args.servos + 1)), policy=args.alarm_policy,
                      enabled=not args.no_guard)
    try:
        controller = Controller(motion_set, LocalBusPort(servobus), host, tick_us=args.tick_us,
                                state_dir=args.state, guard=guard)
    except OSError as exc:
        host.close()
        raise UsageError(f"--state {args.state}: {exc}") from exc
    stopping = []
    # before the path is printed: a client that reads it and signals at once must get a clean stop
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(True))
    print(path, flush=True)
    # a pty has no USB descriptor: tell `maslam ports` / `deploy --port auto` about it
    announced = announce_emulator(path, "controller", state_dir=args.state, servos=args.servos) if keeper else None
    try:
        board.serve(controller, servobus, fd, args.tick_us, persist=bool(args.state), stop=lambda: bool(stopping))
        print("stopped", flush=True)  # the tick loop has ended (what follows is closing files and the interpreter)
    finally:
        overruns = getattr(host, "overruns", 0) or getattr(getattr(host, "inner", None), "overruns", 0)
        if overruns:
            log.warning("dropped %d reply bytes the client did not read (overruns)", overruns)
        host.close()
        if keeper is not None:
            withdraw_emulator(announced)
            os.close(keeper)
    return 0


if __name__ == "__main__":  # pragma: no cover
    from tools.cli import main

    sys.exit(main(["controller", *sys.argv[1:]]))
