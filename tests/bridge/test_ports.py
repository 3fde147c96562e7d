"""`maslam ports`: USB adapters recognised by VID:PID, running emulators found through their discovery files."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys

from serial.tools.list_ports_common import ListPortInfo

from bridge import discovery as ports_cmd
from helpers import REPO
from tools.cli import main


def usb_port(device: str, vid: int | None, pid: int | None, description: str = "n/a") -> ListPortInfo:
    info = ListPortInfo(device, skip_link_detection=True)
    info.vid, info.pid, info.description, info.serial_number = vid, pid, description, "FT1234"
    return info


def test_classify_recognises_u2d2_other_ftdi_and_plain_ports() -> None:
    u2d2 = ports_cmd.classify(usb_port("/dev/ttyUSB0", 0x0403, 0x6014, "USB <-> Serial Converter"))
    assert (u2d2.kind, u2d2.vid_pid, u2d2.serial_number) == ("u2d2", "0403:6014", "FT1234")
    assert "U2D2" in u2d2.description and "USB <-> Serial Converter" in u2d2.description
    ftdi = ports_cmd.classify(usb_port("/dev/ttyUSB1", 0x0403, 0x6001))
    assert ftdi.kind == "ftdi" and "USB2Dynamixel" in ftdi.description and "n/a" not in ftdi.description
    other = ports_cmd.classify(usb_port("/dev/ttyACM0", 0x2341, 0x0043, "Arduino Uno"))
    assert (other.kind, other.vid_pid, other.description) == ("usb-serial", "2341:0043", "Arduino Uno")
    plain = ports_cmd.classify(usb_port("/dev/ttyS0", None, None))
    assert (plain.kind, plain.vid_pid) == ("serial", None)


def test_table_lists_every_entry_with_kind_and_vid_pid() -> None:
    entries = [ports_cmd.classify(usb_port("/dev/ttyUSB0", 0x0403, 0x6014)),
               ports_cmd.PortEntry("/dev/pts/9", "emulator", "maslam controller emulator (pid 1)", pid=1)]
    lines = ports_cmd.format_table(entries).splitlines()
    assert lines[0].split() == ["DEVICE", "KIND", "VID:PID", "DESCRIPTION"]
    assert lines[1].split()[:3] == ["/dev/ttyUSB0", "u2d2", "0403:6014"]
    assert lines[2].split()[:3] == ["/dev/pts/9", "emulator", "-"]


def test_runtime_dir_prefers_override_then_xdg(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("MASLAM_RUNTIME_DIR", str(tmp_path / "rt"))
    assert ports_cmd.runtime_dir() == tmp_path / "rt"
    monkeypatch.delenv("MASLAM_RUNTIME_DIR")
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    assert ports_cmd.runtime_dir() == tmp_path / "maslam"
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    assert ports_cmd.runtime_dir().name == f"maslam-{os.getuid()}"


def test_stale_and_unreadable_discovery_files_are_handled(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("MASLAM_RUNTIME_DIR", str(tmp_path))
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"controller-{dead.pid}.json"
    stale.write_text(json.dumps({"device": "/dev/null", "pid": dead.pid}))
    (tmp_path / "garbage.json").write_text("{not json")
    alive = ports_cmd.announce_emulator("/dev/null", "controller", state_dir="/x")
    assert alive is not None and alive.exists()
    found = ports_cmd.running_emulators()
    assert [(e.device, e.pid, e.state_dir) for e in found] == [("/dev/null", os.getpid(), "/x")]
    assert not stale.exists()  # dead pid: removed
    assert (tmp_path / "garbage.json").exists()  # unreadable: left alone, ignored
    ports_cmd.withdraw_emulator(alive)
    assert ports_cmd.running_emulators() == []


def test_running_controller_is_listed_and_withdrawn_at_exit(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setenv("MASLAM_RUNTIME_DIR", str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "controller", "--pty", "--state", str(tmp_path / "s")],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert select.select([proc.stdout], [], [], 20)[0]
        path = proc.stdout.readline().strip()
        for _ in range(200):  # the file is written right after the path is printed
            if list(tmp_path.glob("controller-*.json")):
                break
            select.select([], [], [], 0.01)
        assert main(["ports", "--json"]) == 0
        listed = json.loads(capsys.readouterr().out)
        assert [(e["device"], e["kind"], e["pid"], e["state_dir"]) for e in listed if e["kind"] == "emulator"] == [
            (path, "emulator", proc.pid, str(tmp_path / "s"))]
        assert main(["ports"]) == 0
        assert path in capsys.readouterr().out
        motions = REPO / "motions" / "humanoid.json"
        assert main(["deploy", str(motions), "--port", "auto", "--dry-run"]) == 0  # auto finds the emulator
        out = capsys.readouterr().out
        assert f"device 'maslam-cm5-emu' firmware 1.0 on {path}" in out and "nothing was written" in out
        second = ports_cmd.announce_emulator(path, "controller")  # as if a second emulator ran (this process)
        try:
            assert main(["deploy", str(motions), "--port", "auto"]) == 2
            assert "several candidates" in capsys.readouterr().err
        finally:
            ports_cmd.withdraw_emulator(second)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
        proc.stdout.close()
    assert list(tmp_path.glob("controller-*.json")) == []
    assert main(["ports", "--json"]) == 0
    assert [e for e in json.loads(capsys.readouterr().out) if e["kind"] == "emulator"] == []
