"""The controller board on a host port in wall time: what `maslam controller` runs.

In a mission the controller is ticked by the run's virtual clock; here it is a board on a bench, plugged into a
pty or a USB adapter, so its 8 ms tick follows the wall clock and a client's bytes are answered as they arrive
(between ticks too, like the real firmware's UART interrupt). Its flash lives in a state folder: the servos'
EEPROM is restored from it at boot and saved back once it stops changing, so a restart keeps what a client wrote.
"""

from __future__ import annotations

import logging
import select
import time
from collections.abc import Callable
from pathlib import Path

from bridge.stream import ByteStream, StreamWrapper
from firmware_emu import flash as fl
from firmware_emu.bus import ServoBus
from firmware_emu.controller import Controller
from firmware_emu.motion.model import MotionFormatError, MotionSet

log = logging.getLogger(__name__)

# EEPROM writes reach the state folder once the servos' EEPROM has not changed for this long: a flash update
# (file, fsync, rename) can take tens of milliseconds on a busy disk, and a client writing several EEPROM
# registers back to back would otherwise see the next reply come after its packet timeout. Stopping always saves.
PERSIST_IDLE_US = 100_000


class PacedStream(StreamWrapper):
    """For `--timing`: a Dynamixel reply leaves after its servo's Return Delay Time plus its wire time."""

    def __init__(self, host: ByteStream, bus: ServoBus) -> None:
        super().__init__(host)
        self.bus = bus

    def _write(self, data: bytes) -> int:
        if data[:2] == b"\xff\xff" and len(data) > 2:
            try:
                servo = self.bus.servo(data[2])
                time.sleep(self.bus.reply_delay_us(servo, len(data)) / 1e6)
            except KeyError:
                pass
        return self.inner.write(data)


def load_boot_motion_set(path: str | None) -> MotionSet | None:
    """The motion set to boot with when flash holds none: `path`, else the project's own set if installed."""
    if path is None:
        try:
            from motions import default_motion_path
        except ImportError:
            return None
        path = str(default_motion_path())
        if not Path(path).exists():
            return None
    from firmware_emu.motion.loader import load_motion_file

    try:
        motion_set, warnings = load_motion_file(path)
    except OSError as exc:
        raise MotionFormatError(f"cannot read: {exc.strerror or exc}", file=path) from exc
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
    bus.reindex()


def eeprom_image(bus: ServoBus) -> bytes:
    return fl.pack_servo_eeproms([(i, s.eeprom_bytes()) for i, s in enumerate(bus.servos)])


def serve(controller: Controller, bus: ServoBus, fd: int | None, tick_us: int, persist: bool,
          stop: Callable[[], bool]) -> None:
    """Tick `controller` every `tick_us` of wall time until `stop()`; answer host bytes as they arrive (`fd` is
    the host's file descriptor to wait on, or None to poll). With `persist`, the servos' EEPROM reaches flash
    once it has stopped changing, and always before returning."""
    restore_eeproms(bus, controller.flash)
    saved = pending = eeprom_image(bus)
    changed_at = 0
    start = time.monotonic_ns() // 1000
    next_tick = 0
    last_advance = 0
    try:
        while not stop():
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
                bus.advance(now - last_advance)
                last_advance = now
                controller.tick(now)
                next_tick += tick_us
                if next_tick < now:  # fell behind (a slow host): do not try to catch up tick by tick
                    next_tick = now + tick_us
            else:
                controller.poll_host(now)
            if persist:
                image = eeprom_image(bus)
                if image != pending:
                    pending, changed_at = image, now
                elif pending != saved and now - changed_at >= PERSIST_IDLE_US:
                    controller.flash.update(**{fl.SECTION_SERVOS: pending})
                    saved = pending
    finally:
        if persist:
            image = eeprom_image(bus)
            if image != saved:
                controller.flash.update(**{fl.SECTION_SERVOS: image})
