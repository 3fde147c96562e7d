"""`maslam controller`: one emulated controller board and its 18 AX-12A servos, served on a pty or a port.

The first line of standard output is the pty's path (flushed at once) so a script or test can start the process
and open the port. The server runs in wall time until SIGINT/SIGTERM. With `--state DIR` the flash (servo EEPROMs,
the deployed motion set) lives in DIR: servo EEPROM changes are committed after the host packet that made them.
"""

from __future__ import annotations

import argparse
import logging
import os
import select
import signal
import sys
import time
from pathlib import Path

from bridge.ports import PtyEnd, open_pty, open_serial
from firmware_emu import flash as fl
from firmware_emu.bus import BusFaults, LocalBusPort, ServoBus
from firmware_emu.controller import Controller
from firmware_emu.load_guard import LoadGuard
from tools.errors import UsageError

log = logging.getLogger(__name__)

# EEPROM writes reach the state folder once the servos' EEPROM has not changed for this long: a flash update
# (file, fsync, rename) can take tens of milliseconds on a busy disk, and a client writing several EEPROM
# registers back to back would otherwise see the next reply come after its packet timeout. Stopping always saves.
PERSIST_IDLE_US = 100_000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--pty", action="store_true", help="serve on a new pty and print its path first (default)")
    where.add_argument("--port", metavar="PATH|URL", help="serve on an existing serial port or pyserial URL")
    parser.add_argument("--state", metavar="DIR", help="keep the flash (servo EEPROM, motion set) in DIR")
    parser.add_argument("--motions", metavar="FILE", help="motion set to boot with when flash holds none")
    parser.add_argument("--servos", type=int, default=18, help="number of servos, IDs 1..N (default 18)")
    parser.add_argument("--tick-us", type=int, default=8000, help="controller tick in microseconds (default 8000)")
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


class SerialHost:
    """A pyserial port as a ByteStream: `read()` returns what is there now (pyserial's read(-1) does not)."""

    def __init__(self, port: object) -> None:
        self.port = port

    def write(self, data: bytes) -> int:
        return self.port.write(data)

    def read(self, size: int = -1) -> bytes:
        waiting = self.port.in_waiting
        if not waiting:
            return b""
        return self.port.read(waiting if size < 0 else min(size, waiting))

    @property
    def in_waiting(self) -> int:
        return self.port.in_waiting

    def close(self) -> None:
        self.port.close()

    def fileno(self) -> int | None:
        try:
            return self.port.fileno()
        except Exception:  # URL handlers (loop://, socket://) may have none
            return None


class PacedHost:
    """Host stream wrapper for `--timing`: a Dynamixel reply leaves after Return Delay Time + its wire time."""

    def __init__(self, host: object, bus: ServoBus) -> None:
        self.host = host
        self.bus = bus

    def write(self, data: bytes) -> int:
        if data[:2] == b"\xff\xff" and len(data) > 2:
            try:
                servo = self.bus.servo(data[2])
                time.sleep(self.bus.reply_delay_us(servo, len(data)) / 1e6)
            except KeyError:
                pass
        return self.host.write(data)

    def read(self, size: int = -1) -> bytes:
        return self.host.read(size)

    @property
    def in_waiting(self) -> int:
        return self.host.in_waiting

    def close(self) -> None:
        self.host.close()


def _load_motion_set(path: str | None):  # noqa: ANN202 - MotionSet or None
    if path is None:
        try:
            from motions import default_motion_path

            path = str(default_motion_path())
        except (ImportError, AttributeError):
            return None
        if not Path(path).exists():
            return None
    from firmware_emu.motion.loader import load_motion_file

    try:
        motion_set, warnings = load_motion_file(path)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--motions {path}: {exc}") from exc
    for w in warnings:
        log.info("%s: %s", path, w)
    return motion_set


def restore_eeproms(bus: ServoBus, store: fl.FlashStore) -> None:
    data = store.sections.get(fl.SECTION_SERVOS)
    if not data:
        return
    try:
        records = fl.unpack_servo_eeproms(data)
    except fl.FlashError as exc:
        log.warning("flash: %s; servos keep factory settings", exc)
        return
    for index, eeprom in records:
        if index < len(bus.servos):
            bus.servos[index].load_eeprom(eeprom)
            bus.servos[index].power_on()
    bus._index()


def eeprom_image(bus: ServoBus) -> bytes:
    return fl.pack_servo_eeproms([(i, s.eeprom_bytes()) for i, s in enumerate(bus.servos)])


def run(args: argparse.Namespace) -> int:
    if args.servos < 1 or args.servos > 253:
        raise UsageError(f"--servos {args.servos}: must be 1..253")
    if args.tick_us < 1000:
        raise UsageError(f"--tick-us {args.tick_us}: must be at least 1000")
    faults = BusFaults(**{name: True for name in args.fault})
    servobus = ServoBus.humanoid(args.servos, bad_checksum=args.bad_checksum, bulk_read=args.bulk_read,
                                 faults=faults)
    motion_set = _load_motion_set(args.motions)
    keeper = None
    if args.port:
        try:
            port = open_serial(args.port)
        except Exception as exc:  # pyserial raises SerialException/ValueError/OSError for a bad path or URL
            raise UsageError(f"--port {args.port}: {exc}") from exc
        host = SerialHost(port)
        fd = host.fileno()
        path = args.port
    else:
        master, path = open_pty()
        host = PtyEnd(master, path, "controller")
        fd = master
        keeper = os.open(path, os.O_RDWR | os.O_NOCTTY)  # holds the slave open: no EIO/hangup between clients
    if args.timing:
        host = PacedHost(host, servobus)
    guard = LoadGuard(servo_ids=tuple(range(1, args.servos + 1)), policy=args.alarm_policy,
                      enabled=not args.no_guard)
    try:
        controller = Controller(motion_set, LocalBusPort(servobus), host, tick_us=args.tick_us,
                                state_dir=args.state, guard=guard)
    except OSError as exc:
        host.close()
        raise UsageError(f"--state {args.state}: {exc}") from exc
    restore_eeproms(servobus, controller.flash)
    saved = pending = eeprom_image(servobus)
    changed_at = 0
    stop = False

    def on_signal(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    # before the path is printed: a client that reads it and signals at once must get a clean stop
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(path, flush=True)
    announced = None
    if keeper is not None:  # a pty has no USB descriptor: tell `maslam ports` / `deploy --port auto` about it
        from tools.ports_cmd import announce_emulator

        announced = announce_emulator(path, "controller", state_dir=args.state, servos=args.servos)

    start = time.monotonic_ns() // 1000
    next_tick = 0
    last_advance = 0
    try:
        while not stop:
            now = time.monotonic_ns() // 1000 - start
            wait = max(0.0, (next_tick - now) / 1e6)
            if fd is not None:
                try:
                    select.select([fd], [], [], wait)
                except InterruptedError:
                    continue
            else:
                time.sleep(min(wait, 0.0005))
            now = time.monotonic_ns() // 1000 - start
            if now >= next_tick:
                servobus.advance(now - last_advance)
                last_advance = now
                controller.tick(now)
                next_tick += args.tick_us
                if next_tick < now:  # fell behind (a slow host): do not try to catch up tick by tick
                    next_tick = now + args.tick_us
            else:
                controller.poll_host(now)
            if args.state:
                image = eeprom_image(servobus)
                if image != pending:
                    pending, changed_at = image, now
                elif pending != saved and now - changed_at >= PERSIST_IDLE_US:
                    controller.flash.update(**{fl.SECTION_SERVOS: pending})
                    saved = pending
    finally:
        if args.state:
            image = eeprom_image(servobus)
            if image != saved:
                controller.flash.update(**{fl.SECTION_SERVOS: image})
        host.close()
        if keeper is not None:
            from tools.ports_cmd import withdraw_emulator

            withdraw_emulator(announced)
            os.close(keeper)
    return 0


if __name__ == "__main__":  # pragma: no cover
    from tools.cli import main

    sys.exit(main(["controller", *sys.argv[1:]]))
