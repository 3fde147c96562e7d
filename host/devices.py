"""Which device a host tool talks to: `--port auto` resolved to one port, and servo id lists.

Shared by deploy and conformance, so both choose a port and read ids the same way; the errors are the tree's
(`bridge.errors`), so the command line gives each its exit code in one place.
"""

from __future__ import annotations

import logging

from bridge.discovery import list_ports
from bridge.errors import DeviceError, MaslamError, UsageError

log = logging.getLogger(__name__)

START_EMULATOR_HINT = "start an emulator with `maslam controller --pty` (it prints its pty path) or plug in the board"


class DeployError(MaslamError):
    """A deploy that could not be done (exit 1: nothing half-done, the active image or old value stays)."""

    exit_code = 1


class NoDevice(DeployError, DeviceError):
    """No port, nothing answering on it, or the port vanished (exit 3)."""

    exit_code = 3


class WrongDevice(DeployError, DeviceError):
    """Something answered, but not the device or bus the command expects (exit 4)."""

    exit_code = 4


class DeviceLost(DeployError, DeviceError):
    """The device vanished mid-way (unplugged, its process killed, its pty closed). Exit 3 like no device: what
    the user does is the same (connect it again, run the same command), and a deploy resumes where it stopped."""

    exit_code = 3


def parse_ids(text: str, what: str = "--scan") -> list[int]:
    """`1-18`, `1,2,5`, `1-4,9` → sorted ids 0..253."""
    ids: set[int] = set()
    try:
        for part in text.split(","):
            part = part.strip()
            lo, _, hi = part.partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if not 0 <= a <= b <= 253:
                raise ValueError(part)
            ids.update(range(a, b + 1))
    except ValueError:
        raise UsageError(f"{what} {text!r}: expected ids 0..253 like 1-18 or 1,2,5") from None
    return sorted(ids)


def resolve_port(port: str, want: str = "controller") -> str:
    """`auto` → the one running emulator, else the one USB serial adapter; NoDevice/UsageError otherwise."""
    if port != "auto":
        return port
    entries = list_ports()
    emulators = [e for e in entries if e.kind == "emulator"]
    u2d2 = [e for e in entries if e.kind == "u2d2"]
    adapters = [e for e in entries if e.kind not in ("emulator", "u2d2")]
    groups = (u2d2, emulators, adapters) if want == "bus" else (emulators, u2d2 + adapters)  # bare bus: a U2D2
    for group in groups:
        if len(group) == 1:
            log.info("--port auto: %s (%s)", group[0].device, group[0].description)
            return group[0].device
        if len(group) > 1:
            listing = ", ".join(f"{e.device} ({e.description})" for e in group)
            raise UsageError(f"--port auto: several candidates: {listing}; choose one with --port")
    raise NoDevice(f"--port auto: no serial adapter or running emulator found; {START_EMULATOR_HINT}")
