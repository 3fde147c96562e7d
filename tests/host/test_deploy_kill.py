"""Acceptance: `maslam deploy` killed at random points (seeded) into `maslam controller --pty --state DIR`.

After every kill the controller is restarted on the same state: it must boot the old or the new motion set, never
a mix, and the new one exactly when the deploy got past COMMIT. A deploy after an interruption resumes (keeps the
blocks already staged) and rewrites a staged block that was corrupted while the controller was down. Both programs
are real subprocesses on a real pty.
"""

from __future__ import annotations

import os
import random
import signal
import struct
import subprocess
import sys
from pathlib import Path

from bridge.controller_client import PhonelinkClient, Refused
from bridge.phonelink import ErrorCode, MsgType
from firmware_emu import flash as fl
from helpers import REPO, Emulator, random_motion_file
from host import deploy as dp

JOINTS = list(range(1, 19))
SEED = 20261214
# Small blocks: over 200 acknowledged steps, so the early resume point stays inside the block writes however far
# the deployer runs ahead of this test's reader on a loaded machine (it ran 25 lines ahead on the CI box).
BLOCK = 32


def controller(state: Path, runtime_dir: Path) -> Emulator:
    return Emulator("--no-guard", "--state", str(state), runtime_dir=runtime_dir)


def booted_motion(path: str) -> tuple[bytes, bool]:
    """(motion section of the active image, whether page 40 — only in the new set — is playable)."""
    with PhonelinkClient.open(path, timeout_s=1.0) as client:
        engine = dp.FlashDeployer(client, b"", {})
        client.hello()
        _gen, sections = fl.decode_image(engine.read_active(), "active")
        try:
            client.request(MsgType.PLAY, struct.pack("<HB", 40, 1))
            playable = True
        except Refused as exc:
            assert exc.reply.code == ErrorCode.NO_SUCH_PAGE
            playable = False
        return sections[fl.SECTION_MOTION], playable


def deploy_cmd(motions: Path, port: str) -> list[str]:
    return [sys.executable, "-m", "tools.cli", "-v", "deploy", str(motions), "--port", port, "--no-progress",
            "--block-size", str(BLOCK)]


def test_killed_deploys_boot_old_or_new_never_a_mix_and_resume(tmp_path) -> None:
    env = {**os.environ, "MASLAM_RUNTIME_DIR": str(tmp_path / "rt")}
    state = tmp_path / "state"
    old_file, old = random_motion_file(tmp_path, "old", 20, 300)
    new_file, new = random_motion_file(tmp_path, "new", 40, 600)
    ctl = controller(state, tmp_path / "rt")
    try:
        done = subprocess.run(deploy_cmd(old_file, ctl.path), cwd=REPO, env=env, capture_output=True, text=True,
                              timeout=60)
        assert done.returncode == 0, done.stderr
        assert booted_motion(ctl.path) == (old, False)
        image_blocks = -(-len(dp.build_image({fl.SECTION_MOTION: new})) // BLOCK)
        log_lines = image_blocks + 6  # identity, erase|resume, a line per block, verified, committed, rebooted,
        # read back: the same count whether a block is written or kept
        rng = random.Random(SEED)
        # last: early in the block writes (line 4 = block 2), so that however far the deployer has run ahead of
        # this reader when its controller is frozen, it is still writing blocks
        points = sorted(rng.sample(range(1, log_lines), 4)) + [4]
        assert image_blocks > 100
        seen_new = False
        for point in points:
            proc = subprocess.Popen(deploy_cmd(new_file, ctl.path), cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, text=True)
            raw = []
            while sum("host.deploy: " in x and "WARNING" not in x for x in raw) < point:
                line = proc.stderr.readline()
                assert line, f"deploy ended before line {point}: {raw}"
                raw.append(line)
            # Freeze the controller first: the deployer cannot get one more step acknowledged, wherever it is
            # (this reader may be behind it); then kill the deployer.
            ctl.proc.send_signal(signal.SIGSTOP)
            proc.kill()
            proc.wait(10)
            ctl.proc.send_signal(signal.SIGCONT)
            # What the deployer had acknowledged when it died is everything it logged, not the lines read so far:
            # on a loaded machine it runs ahead of this reader (that was the flaky "new set booted before its
            # verification": the kill landed after "committed", long after the line that had been read). Each step
            # is logged, and flushed, only after the controller's ACK, so the whole log is its real progress.
            raw += proc.stderr.read().splitlines()
            proc.stderr.close()
            lines = [x.split("host.deploy: ", 1)[1].strip() for x in raw if "host.deploy: " in x and "WARNING" not in x]
            assert ctl.stop() == 0
            if point == points[-1]:  # a torn block in what the killed deploy staged: found by CRC, rewritten
                assert not any(x.startswith("verified") for x in lines), f"ran past the block writes: {lines[-3:]}"
                staging = state / fl.STAGING_NAME
                torn = bytearray(staging.read_bytes())
                assert len(torn) >= 2 * BLOCK
                torn[BLOCK + 17] ^= 0x5A
                staging.write_bytes(bytes(torn))
            ctl = controller(state, tmp_path / "rt")
            motion, playable = booted_motion(ctl.path)
            assert motion in (old, new), f"killed after {lines[-1]!r}: the booted motion set is neither"
            assert playable == (motion == new)
            if any(line == "committed" for line in lines) or seen_new:
                assert motion == new, f"killed after {lines[-1]!r}: commit was acknowledged, old set booted"
            if not any(line.startswith("verified") for line in lines) and not seen_new:
                assert motion == old, f"killed after {lines[-1]!r}: new set booted before its verification"
            seen_new = motion == new
            last_written = sum(line.startswith(("wrote block", "kept block")) for line in lines)
        # the last kill was in the middle of the block writes: the next deploy resumes from the staged blocks
        last = subprocess.run(deploy_cmd(new_file, ctl.path), cwd=REPO, env=env, capture_output=True, text=True,
                              timeout=60)
        assert last.returncode == 0, last.stderr
        assert "resuming:" in last.stderr
        assert "wrote block 2/" in last.stderr and "kept block 1/" in last.stderr  # block 2 was torn
        kept = int(last.stdout.split("kept ")[1].split()[0])
        assert kept >= last_written - 1  # every block whose write was acknowledged, but the torn one
        assert booted_motion(ctl.path) == (new, True)
    finally:
        assert ctl.stop() == 0
