"""The world link under attack with real processes: a keyed `maslam world` and `maslam robot`, and a hostile third
process on the same unix socket that sniffs and injects REPORTs (as the robot) and ENDs (as the world).

Wall time, so the mission's numbers are not reproducible run to run; what must hold is that every injection is
dropped and counted where it lands, the robot is not stopped by a forged END (it runs to the mission's end) and no
forged REPORT is scored. Plus the key-file rules of `--key-file` / `--insecure`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from bridge import world_link as wl
from bridge.auth import TRAILER_BYTES, Authenticator, MissionKey
from bridge.zenoh_conf import open_session
from helpers import REPO, maslam, mission_key_file

GUARD_S = 90.0


class Proc:
    def __init__(self, *args: str) -> None:
        self.popen = subprocess.Popen([sys.executable, "-c", "import sys; from tools.cli import main; sys.exit(main())",
                                       *args], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.out: list[str] = []
        self.err: list[str] = []
        for stream, into in ((self.popen.stdout, self.out), (self.popen.stderr, self.err)):
            threading.Thread(target=lambda s=stream, i=into: [i.append(x.rstrip("\n")) for x in s], daemon=True).start()

    def wait_line(self, prefix: str, timeout: float = GUARD_S) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            hit = next((x for x in self.out if x.startswith(prefix)), None)
            if hit is not None:
                return hit
            if self.popen.poll() is not None:
                time.sleep(0.2)
                hit = next((x for x in self.out if x.startswith(prefix)), None)
                if hit is not None:
                    return hit
                break
            time.sleep(0.02)
        raise AssertionError(f"no {prefix!r}: out {self.out[-10:]} err {self.err[-10:]}")

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
        self.popen.wait(timeout=10)


def test_forged_report_and_end_are_dropped_and_counted_and_change_nothing(tmp_path):
    sock = Path(f"/tmp/mws-{os.getpid()}.sock")
    endpoint = f"unixsock-stream/{sock}"
    key = str(mission_key_file())
    out = tmp_path / "world"
    world = Proc("world", "--listen", endpoint, "--agents", "1", "--minutes", "0.25", "--realm", "sec",
                 "--no-video", "--out", str(out), "--key-file", key)
    robot = None
    try:
        world.wait_line("unixsock-stream/", timeout=30)
        robot = Proc("robot", "--name", "Rogue", "--connect", endpoint, "--realm", "sec", "--key-file", key)
        robot.wait_line("DEPLOYED", timeout=60)
        deployed_at = time.monotonic()
        up, down = wl.up_key("sec", "Rogue"), wl.down_key("sec", "Rogue")
        heard: dict[str, list[bytes]] = {up: [], down: []}

        def sniff(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            if k in heard:
                heard[k].append(sample.payload.to_bytes())

        with open_session(listen=[], connect=[endpoint]) as attacker:
            sub = attacker.declare_subscriber("maslam/mission/sec/**", sniff)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not any(
                    isinstance(wl.decode(d[:-TRAILER_BYTES])[1], wl.Report) for d in list(heard[up])):
                time.sleep(0.05)
            report = next(d for d in list(heard[up]) if isinstance(wl.decode(d[:-TRAILER_BYTES])[1], wl.Report))
            accel = next(d for d in list(heard[down]) if isinstance(wl.decode(d[:-TRAILER_BYTES])[1], wl.Accel))
            seq, real = wl.decode(report[:-TRAILER_BYTES])
            full = wl.Report(real.t_us + 1, True, real.grid * 0 + 255, None, real.stats, real.cycles)
            other_key = Authenticator(MissionKey.generate())
            # As the robot, to the world: a forged map under another key, a real REPORT with its map altered, and a
            # real REPORT again.
            altered = bytearray(report)
            altered[wl.HEADER.size + 30] ^= 0xFF  # a grid cell
            attacker.put(up, wl.seal(other_key, up, wl.encode(full, seq + 1)))
            attacker.put(up, bytes(altered))
            attacker.put(up, report)
            # As the world, to the robot: END under another key, an ACCEL turned into an END, an ACCEL again.
            as_end = bytearray(accel)
            as_end[3] = int(wl.Kind.END)
            attacker.put(down, wl.seal(other_key, down, wl.encode(wl.End(1), 99)))
            attacker.put(down, bytes(as_end))
            attacker.put(down, accel)
            sub.undeclare()
        assert world.popen.wait(timeout=GUARD_S) == 0, world.err[-10:]
        assert robot.popen.wait(timeout=GUARD_S) == 0, robot.err[-10:]
        done = robot.wait_line("DONE", timeout=10)
        assert time.monotonic() - deployed_at > 10.0, "the robot ran to the mission's end, not to the forged END"
        assert "world_link_dropped=3" in done, done
        metrics = json.loads((out / "metrics.json").read_text())
        link = json.loads((out / "world_link.json").read_text())
        auth = link["auth"]
        assert (auth["wrong_key"], auth["forged"], auth["replayed"], auth["unsigned"]) == (1, 1, 1, 0), auth
        assert link["unauthenticated"] == 3 and link["authenticated"] is True
        assert metrics["sim_seconds"] >= 14.0
        assert metrics["time_to_cover_s"] is None, "no forged full map was scored"
        assert metrics["per_robot"][0]["coverage"] < 0.9
    finally:
        for p in (robot, world):
            if p is not None:
                p.stop()
        sock.unlink(missing_ok=True)


def test_world_and_robot_refuse_to_start_without_a_private_key(tmp_path):
    public = tmp_path / "public.key"
    MissionKey.generate().write(public)
    public.chmod(0o644)
    short = tmp_path / "short.key"
    short.write_text("abcd\n")
    short.chmod(0o600)
    cases = [
        (("world", "--listen", "tcp/127.0.0.1:0"), "no --key-file"),
        (("robot", "--name", "r", "--connect", "tcp/127.0.0.1:7447"), "no --key-file"),
        (("world", "--listen", "tcp/127.0.0.1:0", "--key-file", str(public)), "mode 0644 lets others read it"),
        (("robot", "--name", "r", "--connect", "tcp/127.0.0.1:7447", "--key-file", str(tmp_path / "none")),
         "No such file"),
        (("robot", "--name", "r", "--connect", "tcp/127.0.0.1:7447", "--key-file", str(short)), "line 1: 2 bytes"),
        (("robot", "--name", "r", "--connect", "tcp/127.0.0.1:7447", "--key-file", str(short), "--insecure"),
         "give one of them"),
    ]
    for argv, reason in cases:
        r = maslam(*argv, timeout=60)
        assert r.returncode == 2, (argv, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and reason in lines[0] and "Traceback" not in r.stderr, (argv, r.stderr)
    made = maslam("key", str(tmp_path / "new.key"))
    assert made.returncode == 0 and (tmp_path / "new.key").stat().st_mode & 0o777 == 0o600
    assert MissionKey.from_file(tmp_path / "new.key").key_id.hex() in made.stdout
    again = maslam("key", str(tmp_path / "new.key"))
    assert again.returncode == 2 and "File exists" in again.stderr
