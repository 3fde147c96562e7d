"""A client that stops reading must not stop the controller (issue 18): like a UART, `maslam controller --pty`
drops the replies the host does not take, counts them, keeps answering, and stops within 0.5 s of SIGTERM.

On main the controller's pty write waited for room forever: no motion ticks, and SIGTERM ignored for more than
8 s. Real subprocess, real pty. MASLAM_NONREADER_S sets how long the client floods without reading (default 5;
the issue's acceptance is 60).
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import time

from bridge import dynamixel as dx
from helpers import Emulator

FLOOD_S = float(os.environ.get("MASLAM_NONREADER_S", "5"))


def _read_all(fd: int, quiet_s: float = 0.2) -> bytes:
    out = bytearray()
    while select.select([fd], [], [], quiet_s)[0]:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            break
        if not chunk:
            break
        out += chunk
    return bytes(out)


def test_a_client_that_stops_reading_leaves_the_controller_answering_and_stoppable(tmp_path):
    emu = Emulator("--no-guard", runtime_dir=tmp_path / "rt", stderr=subprocess.PIPE)
    fd = os.open(emu.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        ping = dx.instruction(1, dx.PING)
        burst = ping * 200
        flooded = 0
        deadline = time.monotonic() + FLOOD_S
        while time.monotonic() < deadline:  # requests in, replies never read: the pty's buffer fills up
            try:
                flooded += os.write(fd, burst)
            except BlockingIOError:
                time.sleep(0.001)
        assert flooded > 200_000, "enough requests to fill any pty buffer with replies"
        _read_all(fd)  # the client reads again: the controller must still be there and answering promptly
        os.write(fd, ping)
        start = time.monotonic()
        reply = b""
        while b"\xff\xff\x01\x02" not in reply and time.monotonic() - start < 2.0:
            reply += _read_all(fd, 0.05)
        answered_in = time.monotonic() - start
        assert b"\xff\xff\x01\x02\x00" in reply, reply[-40:]
        assert answered_in < 0.5
        try:  # and flooding again, unread, while it is told to stop
            os.write(fd, burst)
        except BlockingIOError:
            pass
        sent = time.monotonic()
        emu.proc.send_signal(signal.SIGTERM)
        assert select.select([emu.proc.stdout], [], [], 5)[0]
        said = emu.proc.stdout.readline().strip()
        stopped_in = time.monotonic() - sent  # the tick loop has ended and the flash is saved
        code = emu.proc.wait(5)
        exited_in = time.monotonic() - sent  # ... and the interpreter has gone (slow on a loaded machine)
        err = emu.proc.stderr.read()
    finally:
        os.close(fd)
        if emu.proc.poll() is None:
            emu.proc.kill()
            emu.proc.wait(5)
        for pipe in (emu.proc.stdout, emu.proc.stderr):
            if pipe is not None:
                pipe.close()
    assert code == 0 and said == "stopped"
    assert stopped_in < 0.5, f"SIGTERM took {stopped_in:.2f} s to stop the controller"
    assert exited_in < 3.0
    assert "overruns" in err and "Traceback" not in err, err[-500:]
    print(f"\nflooded {flooded:,} request bytes in {FLOOD_S:g} s; answered after in {answered_in * 1000:.0f} ms; "
          f"stopped {stopped_in * 1000:.0f} ms after SIGTERM (exited after {exited_in * 1000:.0f} ms); "
          f"{err.strip().splitlines()[-1]}")
