"""`maslam deploy`: a motion set into a controller's flash, or EEPROM settings onto a bare servo bus.

The engines are in host/deploy.py; this module picks the port, builds the image, shows progress and turns every
failure into one clear line and an exit code (docs/tools.md): 0 done, 1 failed (nothing half-done: the active
image or the servo's previous value stays), 2 bad arguments or input file, 3 no device, 4 not the expected device
or a bus that does not match the configuration.
"""

from __future__ import annotations

import argparse
import logging

from host import deploy as dp
from host.devices import START_EMULATOR_HINT, DeployError, DeviceLost, NoDevice, parse_ids, resolve_port
from tools.cli import progress_bar
from tools.errors import UsageError

# The SDK waits about 34 ms for a status packet (twice its 16 ms USB latency timer plus the packet time): a host
# that stalls longer, or an adapter with a slow latency timer, loses a reply now and then. Servo reads, writes and
# pings are idempotent, so they are resent at least this often.
SDK_MIN_RETRIES = 4

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("motions", nargs="?", metavar="MOTIONS",
                        help="motion file: project JSON, RoboPlus .mtn or Motion512 (converted to the project format)")
    parser.add_argument("--port", default="auto", metavar="PORT|auto",
                        help="serial device, pyserial URL, or auto (a running emulator, else the one USB adapter)")
    parser.add_argument("--config", metavar="FILE", help="controller configuration (JSON) deployed with the motions")
    parser.add_argument("--expect", metavar="NAME", help="device name the controller must report (default: any "
                                                         f"name starting with {dp.EXPECTED_NAME_PREFIX!r})")
    parser.add_argument("--dry-run", action="store_true",
                        help="check the files and the device, show what would be written, write nothing")
    parser.add_argument("--block-size", type=int, default=dp.DEFAULT_BLOCK, help="FLASH_WRITE block (bytes)")
    parser.add_argument("--timeout", type=float, default=0.5, help="seconds to wait for each reply (default 0.5)")
    parser.add_argument("--retries", type=int, default=2,
                        help=f"resends of an unanswered request (default 2; servo reads and writes through the SDK "
                             f"at least {SDK_MIN_RETRIES})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    servo = parser.add_argument_group("bare servo bus")
    servo.add_argument("--servo-config", metavar="FILE", help="write EEPROM settings from FILE (JSON) to the servos")
    servo.add_argument("--force", action="store_true", help="write even if the bus does not match the config")
    servo.add_argument("--scan", default="0-253", metavar="IDS", help="ids to scan, e.g. 1-18 or 1,2,5 (default 0-253)")
    servo.add_argument("--baud", type=int, default=1_000_000, help="bus speed (default 1000000)")
    servo.add_argument("--latency-ms", type=float, default=None,
                       help="USB latency allowance per reply (default the SDK's 16 ms; 1 for a tuned U2D2 or a pty)")


def run(args: argparse.Namespace) -> int:
    if args.retries < 0 or args.timeout <= 0:
        raise UsageError("--timeout must be positive and --retries at least 0")
    if args.servo_config:
        if args.motions:
            raise UsageError("give either MOTIONS or --servo-config, not both")
        return deploy_servo_config(args)
    if not args.motions:
        raise UsageError("nothing to deploy: give a MOTIONS file or --servo-config FILE")
    return deploy_motions(args)


def deploy_motions(args: argparse.Namespace) -> int:
    from bridge.controller_client import PhonelinkClient

    if not 1 <= args.block_size <= dp.WRITE_MAX:
        raise UsageError(f"--block-size {args.block_size}: must be 1..{dp.WRITE_MAX}")
    try:
        motion_set, sections, image, summary = dp.prepare_image(args.motions, args.config, args.block_size)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    blocks = -(-len(image) // args.block_size)
    try:
        port_name = resolve_port(args.port)
    except NoDevice:
        if args.dry_run:
            print(summary)
            print("dry run: no device found, so nothing was checked on a device")
            return 0
        raise
    try:
        client = PhonelinkClient.open(port_name, timeout_s=args.timeout, retries=args.retries)
    except (OSError, ValueError) as exc:
        raise NoDevice(f"--port {port_name}: cannot open: {exc}; {START_EMULATOR_HINT}") from None
    try:
        with client:
            result = _flash(args, client, image, sections, motion_set, port_name, blocks, summary)
    except OSError as exc:  # the port vanished outside the engine's steps (dry run, closing)
        raise DeviceLost(f"{port_name}: device lost ({exc.strerror or exc}); run the same command again") from None
    if result is None:
        return 0
    print(summary)
    print(f"deployed to {result.plan.identity.name!r} on {port_name}: wrote {result.written} blocks, "
          f"kept {result.skipped} already staged, rewrote {result.rewritten}; committed, rebooted, read back")
    return 0


def _flash(args: argparse.Namespace, client, image: bytes, sections: dict, motion_set, port_name: str,  # noqa: ANN001
           blocks: int, summary: str) -> dp.DeployResult | None:
    """The deploy (or the dry run's plan, printed; None) on an open client."""
    from bridge.controller_client import ClientError

    try:
        with progress_bar(blocks, "deploy", args.no_progress or args.dry_run) as update:
            engine = dp.FlashDeployer(client, image, sections, expect_name=args.expect,
                                      block_size=args.block_size, port_name=port_name, progress=update,
                                      joints=list(motion_set.joints))
            if args.dry_run:
                plan = engine.plan()
                ident = plan.identity
                print(summary)
                print(f"device {ident.name!r} firmware {ident.firmware[0]}.{ident.firmware[1]} on {port_name}: "
                      f"slot {ident.flash_slot_size} bytes x {ident.flash_slots}")
                print(f"dry run: would {'erase and ' if plan.erase else ''}write {plan.to_write} of "
                      f"{plan.blocks} blocks ({plan.blocks - plan.to_write} already staged), verify, commit, "
                      "reboot; nothing was written")
                return None
            return engine.run()
    except ClientError as exc:
        raise DeployError(f"{port_name}: {exc}; the active image is unchanged unless the read-back "
                             "of a later deploy says otherwise") from None


def deploy_servo_config(args: argparse.Namespace) -> int:
    from bridge.controller_client import ClientError, sdk_port

    try:
        config = dp.load_servo_config(args.servo_config)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    scan_ids = parse_ids(args.scan)
    port_name = resolve_port(args.port, want="bus")
    try:
        port = sdk_port(port_name, args.baud, args.latency_ms)
    except ClientError as exc:
        raise NoDevice(f"{exc}; {START_EMULATOR_HINT}") from None
    try:
        engine = dp.ServoConfigurator(port, config, scan_ids, port_name, retries=max(args.retries, SDK_MIN_RETRIES))
        scan = engine.scan()
        if not scan.found:
            raise NoDevice(f"{port_name}: no servo answered a ping on ids {args.scan} at {args.baud} bps")
        engine.check(scan, args.force)
        if args.dry_run:
            print(f"{port_name}: found {sorted(scan.found)}; would configure "
                  f"{[s.id for s in config.servos if s.id in scan.found]}; nothing was written")
            return 0
        with progress_bar(len(config.servos), "servos", args.no_progress) as update:
            results = engine.apply(scan, update)
    finally:
        port.closePort()
    for r in results:
        if r.skipped:
            print(f"servo {r.id}: skipped ({r.skipped})")
        else:
            changes = ", ".join(f"{k}={v}" for k, v in r.written.items()) or "already as configured"
            print(f"servo {r.id}{' -> ' + str(r.final_id) if r.final_id != r.id else ''}: {changes}; read back OK")
    return 0
