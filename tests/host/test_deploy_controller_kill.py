"""Acceptance (issue 18): the controller killed at 20 seeded points of a `maslam deploy` — its pty vanishes.

Every deploy whose device died must end with exit 3 and one line (never a traceback); the restarted controller
boots the old set or the new one, never a mix, with no temporary flash file left; and the same command run again
resumes and boots the new set. Real subprocesses on a real pty.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
from pathlib import Path

from firmware_emu import flash as fl
from helpers import REPO, Emulator, random_motion_file

ROUNDS = 20
SEED = 20261217
JOINTS = list(range(1, 19))


def _deploy(motions: Path, port: str, *flags: str) -> list[str]:
    return [sys.executable, "-m", "tools.cli", *flags, "deploy", str(motions), "--port", port, "--no-progress",
            "--block-size", "128"]


def _active(state: Path) -> bytes:
    """What the next boot loads (the newest valid slot), read from the state folder."""
    store = fl.FlashStore(state)
    store.boot()
    return store.sections.get(fl.SECTION_MOTION, b"")


def test_a_controller_killed_mid_deploy_gives_exit_3_and_the_rerun_resumes(tmp_path):
    rt = tmp_path / "rt"
    env = {**os.environ, "MASLAM_RUNTIME_DIR": str(rt)}
    state = tmp_path / "state"
    sets = [random_motion_file(tmp_path, "old", 20, 1), random_motion_file(tmp_path, "new", 40, 2)]
    rng = random.Random(SEED)
    ctl = Emulator("--no-guard", "--state", str(state), runtime_dir=rt)
    outcomes = {"lost": 0, "finished_first": 0, "tracebacks": 0}
    messages = []
    resumed = 0  # reruns that kept blocks the killed deploy had staged
    try:
        first = subprocess.run(_deploy(sets[0][0], ctl.path), cwd=REPO, env=env, capture_output=True, text=True,
                               timeout=120)
        assert first.returncode == 0, first.stderr
        for round_no in range(ROUNDS):
            active = _active(state)
            target_file, target = sets[1] if active == sets[0][1] else sets[0]
            before = active
            # -v: the deployer logs each acknowledged step; the controller dies after a seeded number of them
            # (handshake, survey, erase, blocks, verification, commit, reboot), wherever the deployer has got to.
            proc = subprocess.Popen(_deploy(target_file, ctl.path, "-v"), cwd=REPO, env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
            point = rng.randrange(1, 30)
            err_lines = []
            while sum("host.deploy: " in x for x in err_lines) < point:
                line = proc.stderr.readline()
                if not line:
                    break
                err_lines.append(line)
            ctl.proc.send_signal(signal.SIGKILL)
            ctl.proc.wait(10)
            for pipe in (ctl.proc.stdout, ctl.proc.stderr):
                if pipe is not None:
                    pipe.close()
            out, rest = proc.communicate(timeout=120)
            err = "".join(err_lines) + rest
            outcomes["tracebacks"] += "Traceback" in err
            if proc.returncode == 0:
                outcomes["finished_first"] += 1
            else:
                lines = [x for x in err.splitlines() if not x.startswith(("INFO ", "WARNING ", "DEBUG "))]
                assert proc.returncode == 3, (round_no, proc.returncode, err[-2000:])
                assert len(lines) == 1 and lines[0].startswith("maslam deploy: "), (round_no, err[-2000:])
                assert "device lost" in lines[0], lines
                outcomes["lost"] += 1
                messages.append(lines[0])
            ctl = Emulator("--no-guard", "--state", str(state), runtime_dir=rt)
            assert not list(state.glob(".*.tmp")), "the boot removed stale temporary flash files"
            booted = _active(state)
            assert booted in (before, target), f"round {round_no}: the booted set is neither old nor new"
            again = subprocess.run(_deploy(target_file, ctl.path), cwd=REPO, env=env, capture_output=True,
                                   text=True, timeout=120)
            assert again.returncode == 0, (round_no, again.stderr[-2000:])
            assert _active(state) == target
            resumed += int(again.stdout.split("kept ")[1].split()[0]) > 0
    finally:
        ctl.stop()
    assert outcomes["tracebacks"] == 0
    assert outcomes["lost"] >= ROUNDS // 2, (outcomes, messages)
    assert any("device lost at block" in m and "run the same command again to resume" in m for m in messages), \
        messages
    assert resumed >= 1, "a rerun after a kill during the block writes keeps what was staged"
    print(f"\n{outcomes}, {resumed} reruns resumed; e.g. {messages[:3]}")
