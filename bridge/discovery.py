"""Which serial ports could be a robot: USB adapters (U2D2, other FTDI) and running emulators.

Why emulators announce themselves: a pty has no USB descriptor, so `serial.tools.list_ports` cannot tell an
emulator's pty from any other terminal. `maslam controller --pty` therefore writes a small JSON file (pty path,
pid, state dir) into a per-user runtime directory and removes it at exit; a file whose pid is gone (a killed
emulator) is stale and removed by whoever lists the directory.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

FTDI_VID = 0x0403
U2D2_PID = 0x6014  # ROBOTIS U2D2 (FT232H)
USB2DXL_PID = 0x6001  # USB2Dynamixel is believed to be an FT232R (unconfirmed)
RUNTIME_ENV = "MASLAM_RUNTIME_DIR"  # overrides the directory (tests, several users of one account)


@dataclass
class PortEntry:
    device: str
    kind: str  # "u2d2", "ftdi", "usb-serial", "serial", "emulator"
    description: str
    vid_pid: str | None = None  # "0403:6014"
    serial_number: str | None = None
    pid: int | None = None  # emulator process id
    state_dir: str | None = None


# ------------------------------------------------------------------------------------------- emulator discovery
def runtime_dir() -> Path:
    """$MASLAM_RUNTIME_DIR, else $XDG_RUNTIME_DIR/maslam, else <tmp>/maslam-<uid> (private to this user)."""
    if os.environ.get(RUNTIME_ENV):
        return Path(os.environ[RUNTIME_ENV])
    if os.environ.get("XDG_RUNTIME_DIR"):
        return Path(os.environ["XDG_RUNTIME_DIR"]) / "maslam"
    return Path(tempfile.gettempdir()) / f"maslam-{os.getuid()}"


def announce_emulator(device: str, kind: str = "controller", **info: object) -> Path | None:
    """Write this process's discovery file; None (logged) if the runtime dir is unusable — discovery is a
    convenience, never a reason for an emulator not to start."""
    try:
        directory = runtime_dir()
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        path = directory / f"{kind}-{os.getpid()}.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"device": device, "kind": kind, "pid": os.getpid(), **info}))
        os.replace(tmp, path)
        return path
    except OSError as exc:
        log.warning("cannot announce %s in %s: %s", device, runtime_dir(), exc)
        return None


def withdraw_emulator(path: Path | None) -> None:
    if path is not None:
        try:
            path.unlink(missing_ok=True)
        except OSError as exc:
            log.warning("cannot remove %s: %s", path, exc)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def running_emulators() -> list[PortEntry]:
    """Announced emulators whose process is alive and whose pty still exists; stale files are removed."""
    directory = runtime_dir()
    out: list[PortEntry] = []
    if not directory.is_dir():
        return out
    for path in sorted(directory.glob("*.json")):
        try:
            info = json.loads(path.read_text())
            pid, device = int(info["pid"]), str(info["device"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.info("ignoring unreadable discovery file %s: %s", path, exc)
            continue
        if not _alive(pid) or not os.path.exists(device):
            log.info("removing stale discovery file %s (pid %d)", path, pid)
            path.unlink(missing_ok=True)
            continue
        kind = str(info.get("kind", "controller"))
        state = info.get("state_dir")
        out.append(PortEntry(device, "emulator", f"maslam {kind} emulator (pid {pid})", pid=pid,
                             state_dir=str(state) if state else None))
    return out


# ------------------------------------------------------------------------------------------- USB classification
def classify(port: object) -> PortEntry:
    """A `serial.tools.list_ports` ListPortInfo → entry with what it most likely is."""
    vid, pid = getattr(port, "vid", None), getattr(port, "pid", None)
    device = str(getattr(port, "device", ""))
    desc = str(getattr(port, "description", "") or "")
    vid_pid = f"{vid:04x}:{pid:04x}" if vid is not None and pid is not None else None
    serial_number = getattr(port, "serial_number", None)
    if vid == FTDI_VID and pid == U2D2_PID:
        kind, desc = "u2d2", f"ROBOTIS U2D2 (FTDI FT232H){' - ' + desc if desc and desc != 'n/a' else ''}"
    elif vid == FTDI_VID:
        hint = " (maybe a USB2Dynamixel)" if pid == USB2DXL_PID else ""
        kind, desc = "ftdi", f"FTDI USB serial adapter{hint}{' - ' + desc if desc and desc != 'n/a' else ''}"
    elif vid is not None:
        kind = "usb-serial"
    else:
        kind = "serial"
    return PortEntry(device, kind, desc, vid_pid, serial_number)


def list_ports(include_plain: bool = False) -> list[PortEntry]:
    """Running emulators first, then USB adapters (U2D2 before other FTDI); plain UARTs only if asked."""
    from serial.tools import list_ports as lp

    order = {"emulator": 0, "u2d2": 1, "ftdi": 2, "usb-serial": 3, "serial": 4}
    hardware = [classify(p) for p in lp.comports()]
    entries = running_emulators() + [e for e in hardware if include_plain or e.kind != "serial"]
    return sorted(entries, key=lambda e: (order[e.kind], e.device))


def format_table(entries: list[PortEntry]) -> str:
    rows = [("DEVICE", "KIND", "VID:PID", "DESCRIPTION")]
    rows += [(e.device, e.kind, e.vid_pid or "-", e.description) for e in entries]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join(f"{r[0]:<{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}" for r in rows)
