"""`maslam conformance`: Protocol 1.0 conformance checks (host/conformance.py) against any port, with the official
dynamixel_sdk as the client.

Read-only by default so it is safe on a robot someone cares about; `--write` adds checks that change settings
(each restores them). Exit code 0 only when every selected check passes; 1 when one fails; 2 bad arguments;
3 no port or no servo answering.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from bridge.errors import DeviceError
from host import conformance as cf
from tools.errors import UsageError

EXIT_OK, EXIT_FAILED, EXIT_NO_DEVICE = 0, 1, 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", default="auto", metavar="PORT|auto",
                        help="serial device, pyserial URL, or auto (a U2D2, else a running emulator)")
    parser.add_argument("--ids", default="1-18", metavar="IDS",
                        help="servos to check, e.g. 1-18 or 1,3,5 (default 1-18; ids that do not answer a ping "
                             "are reported and left out)")
    parser.add_argument("--write", action="store_true", help="also run checks that change settings (restored after)")
    parser.add_argument("--check", action="append", metavar="NAME", help="run only this check (repeatable)")
    parser.add_argument("--list", action="store_true", help="list the checks and exit")
    parser.add_argument("--json", metavar="PATH", help="write a JSON report to PATH ('-' for standard output)")
    parser.add_argument("--model", type=int, default=12, help="expected model number (default 12, AX-12/12A)")
    parser.add_argument("--absent-id", type=int, default=253, help="an id no servo uses (default 253)")
    parser.add_argument("--baud", type=int, default=1_000_000, help="bus speed (default 1000000)")
    parser.add_argument("--latency-ms", type=float, default=16.0,
                        help="USB latency allowance per reply (default 16 as in the SDK; 1-4 for a pty)")
    parser.add_argument("--retries", type=int, default=0,
                        help="resend a request whose reply is late (default 0: strict; the report counts retries)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if args.list:
        for check in cf.CHECKS:
            scope = "servo" if check.per_servo else "bus"
            print(f"{check.name:<26} {'write' if check.writes else 'read ':<5} {scope:<5} {check.summary}")
        return EXIT_OK
    from bridge.controller_client import sdk_port
    from host.devices import parse_ids, resolve_port
    from tools.cli import progress_bar

    ids = parse_ids(args.ids, "--ids")
    if not 0 <= args.absent_id <= 253:
        raise UsageError(f"--absent-id {args.absent_id}: must be 0..253")
    if args.latency_ms <= 0 or args.retries < 0:
        raise UsageError("--latency-ms must be positive and --retries at least 0")
    try:
        checks = cf.select_checks(args.write, args.check)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        port_name = resolve_port(args.port, want="bus")
        port = sdk_port(port_name, args.baud, args.latency_ms)
    except DeviceError as exc:
        print(f"maslam conformance: {exc}", file=sys.stderr)
        return EXIT_NO_DEVICE
    done = [0]  # checks finished, for the line if the port vanishes
    try:
        bus = cf.Bus(port, latency_ms=args.latency_ms, retries=args.retries)
        present = [sid for sid in ids if bus.ph.ping(port, sid)[1] == 0]  # COMM_SUCCESS
        if not present:  # replies the SDK cannot parse (bad checksums...) still mean a servo is there to judge
            present = [sid for sid in ids if bus.exchange(cf.dx.instruction(sid, cf.dx.PING))]
        absent = sorted(set(ids) - set(present))
        if not present:
            print(f"maslam conformance: {port_name}: no servo answered a ping on ids {args.ids} at {args.baud} bps",
                  file=sys.stderr)
            return EXIT_NO_DEVICE
        total = sum(len(present) if c.per_servo else 1 for c in checks)

        def step(n: int) -> None:
            done[0] += n
            update(n)

        with progress_bar(total, "checks", args.no_progress) as update:
            results = cf.run_checks(bus, present, checks, cf.Context(args.model, args.absent_id), step)
    except cf.PORT_GONE as exc:  # the port vanished (unplugged, the emulator killed): one line, exit 3
        reason = getattr(exc, "strerror", None) or (exc.args[-1] if exc.args else type(exc).__name__)
        print(f"maslam conformance: {port_name}: device lost after {done[0]} checks ({reason}); run the same "
              "command again", file=sys.stderr)
        return EXIT_NO_DEVICE
    finally:
        with contextlib.suppress(*cf.PORT_GONE):
            port.closePort()
    report = cf.report(results, port_name, present, args.write)
    report["not_answering"] = absent
    report["retries"] = bus.retried
    if args.json == "-":
        print(json.dumps(report, indent=2))
    else:
        print(cf.format_table(results))
        counts = report["counts"]
        print(f"{port_name}: servos {present}{f' (no answer from {absent})' if absent else ''}: "
              f"{counts['pass']} passed, {counts['fail']} failed, {counts['skip']} skipped")
        if args.json:
            Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return EXIT_OK if report["passed"] else EXIT_FAILED
