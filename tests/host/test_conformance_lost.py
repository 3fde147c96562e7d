"""A conformance run whose port vanishes mid-way (the emulator killed) ends with one line and exit 3 (issue 18)."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys

from helpers import REPO, Emulator


def test_conformance_on_a_port_that_vanishes_exits_3_with_one_line(tmp_path):
    emu = Emulator("--no-guard", runtime_dir=tmp_path / "rt")
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "-v", "conformance", "--port", emu.path, "--ids",
                             "1-18", "--write", "--no-progress", "--latency-ms", "1"], cwd=REPO,
                            env={**os.environ, "MASLAM_RUNTIME_DIR": str(tmp_path / "rt")},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        logged = []
        while len(logged) < 3:  # the checks are under way
            assert select.select([proc.stderr], [], [], 60)[0], "conformance logged nothing"
            line = proc.stderr.readline()
            assert line, proc.communicate()
            logged.append(line)
        emu.proc.send_signal(signal.SIGKILL)
        emu.proc.wait(10)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for pipe in (emu.proc.stdout, emu.proc.stderr):
            if pipe is not None:
                pipe.close()
    err = "".join(logged) + err
    lines = [x for x in err.splitlines() if not x.startswith(("INFO ", "WARNING ", "DEBUG "))]
    assert proc.returncode == 3, err[-2000:]
    assert "Traceback" not in err
    assert len(lines) == 1 and "device lost after" in lines[0] and "run the same command again" in lines[0], lines
