"""`maslam controller` as a process: --port on an existing pty, --timing, phonelink through the pty, bad args."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
import tty

from bridge import dynamixel as dx
from bridge import phonelink as pl
from bridge.phonelink import MsgType
from helpers import REPO


def start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tools.cli", "controller", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def read_exact(fd: int, n: int, timeout: float = 5.0) -> bytes:
    out = b""
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 0.05)
        if r:
            out += os.read(fd, n - len(out))
    return out


def test_serves_on_existing_port_with_timing_and_answers_phonelink() -> None:
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    path = os.ttyname(slave)
    proc = start("--port", path, "--timing")
    try:
        assert proc.stdout.readline().strip() == path
        os.write(master, dx.instruction(3, dx.PING))
        assert read_exact(master, 6) == dx.status(3, 0)
        os.write(master, pl.Message(MsgType.HELLO, 5).encode())
        parser = pl.MessageParser()
        got: list[pl.Message] = []
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            got = parser.feed(read_exact(master, 1, 0.1))
        assert got and got[0].type == MsgType.IDENTITY and got[0].payload.endswith(b"maslam-cm5-emu")
        # the project motion set is booted: PLAY "stand" and wait for its MOTION_DONE
        os.write(master, pl.play(6, 1, 1).encode())
        got = []
        deadline = time.monotonic() + 20
        while not any(m.type == MsgType.MOTION_DONE for m in got) and time.monotonic() < deadline:
            got += parser.feed(read_exact(master, 1, 0.1))
        assert [m.type for m in got] == [MsgType.ACK, MsgType.MOTION_DONE]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
        os.close(master)
        os.close(slave)


def test_bad_arguments_exit_2_with_a_reason() -> None:
    for args, reason in [(["--servos", "0"], "--servos 0"), (["--port", "/nonexistent/tty"], "/nonexistent/tty"),
                         (["--motions", "/nonexistent.json"], "--motions")]:
        proc = subprocess.run([sys.executable, "-m", "tools.cli", "controller", *args], cwd=REPO,
                              capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2, (args, proc.stderr)
        assert reason in proc.stderr and "Traceback" not in proc.stderr
