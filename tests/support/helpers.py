"""What several test boxes share: where the repository and the third-party data are, and the launchers for the
processes the tests talk to (the controller emulator, the `maslam` command), so each lives once.

Importable from any test as `helpers` (pyproject's pytest `pythonpath`; not `tests/` itself, whose box folders
would shadow the packages of the same names); fixtures built on it are in conftest.py.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

MOTIONS = REPO / "motions" / "humanoid.json"


def _shared_mtn() -> Path | None:
    """`<repo>/../shared/data/mtn` (read from there, never copied); a git worktree sits deeper, so search up."""
    for parent in REPO.parents:
        candidate = parent / "shared" / "data" / "mtn"
        if candidate.is_dir():
            return candidate
    return None


MTN = _shared_mtn()


def maslam(*args: str, env: dict[str, str] | None = None, timeout: float = 120,
           **kwargs) -> subprocess.CompletedProcess:
    """Run `maslam ARGS` as a user would (a fresh interpreter in the repository), capturing its output."""
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=timeout, **kwargs)


def maslam_process(*args: str) -> subprocess.Popen:
    """`maslam ARGS` as a long-running process (a router, a world) with text pipes; the caller stops and reaps it."""
    return subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=REPO,
                            env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


class Emulator:
    """`maslam controller --pty ARGS` as its own process; `path` is the pty it printed. `stop()` (SIGTERM) returns
    its exit code. `runtime_dir` keeps its discovery file away from other tests and emulators."""

    def __init__(self, *args: str, runtime_dir: Path | None = None, stderr: int | None = subprocess.DEVNULL) -> None:
        env = dict(os.environ)
        if runtime_dir is not None:
            env["MASLAM_RUNTIME_DIR"] = str(runtime_dir)
        self.proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "controller", "--pty", *args], cwd=REPO,
                                     env=env, stdout=subprocess.PIPE, stderr=stderr, text=True)
        if not select.select([self.proc.stdout], [], [], 20)[0]:
            self.proc.kill()
            raise AssertionError("controller did not print its pty path")
        self.path = self.proc.stdout.readline().strip()
        assert self.path.startswith("/dev/"), self.path

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(10)
        finally:
            for pipe in (self.proc.stdout, self.proc.stderr):
                if pipe is not None:
                    pipe.close()


@contextmanager
def emulator(*args: str, runtime_dir: Path | None = None):
    """An emulator for the duration of a `with`; it must stop cleanly (exit 0) at the end."""
    emu = Emulator(*args, runtime_dir=runtime_dir)
    try:
        yield emu.path
    finally:
        assert emu.stop() == 0


@contextmanager
def sdk_client(path: str, baudrate: int = 1_000_000, latency_ms: float | None = None):
    """The official dynamixel-sdk on `path`: (PortHandler, PacketHandler for Protocol 1.0)."""
    from dynamixel_sdk import PacketHandler

    from bridge.controller_client import sdk_port

    port = sdk_port(path, baudrate, latency_ms)
    try:
        yield port, PacketHandler(1.0)
    finally:
        port.closePort()


_KEY_FILE: list[Path] = []


def mission_key_file() -> Path:
    """One mission key file (mode 600) for this test session's `maslam world` and `maslam robot` processes: they
    refuse to start without `--key-file` or `--insecure`."""
    if not _KEY_FILE:
        import atexit
        import shutil
        import tempfile

        from bridge.auth import MissionKey

        folder = Path(tempfile.mkdtemp(prefix="maslam-key-"))
        atexit.register(shutil.rmtree, folder, True)
        _KEY_FILE.append(MissionKey.generate().write(folder / "mission.key"))
    return _KEY_FILE[0]


def with_key(args: tuple[str, ...] | list[str]) -> list[str]:
    """`args` plus `--key-file` for the commands that need a key (world, robot) unless a key flag is given."""
    args = list(args)
    if args and args[0] in ("world", "robot") and "--key-file" not in args and "--insecure" not in args:
        args += ["--key-file", str(mission_key_file())]
    return args


def random_motion_file(folder: Path, name: str, pages: int, seed: int) -> tuple[Path, bytes]:
    """A motion set of random key frames (seeded), so its compressed flash image spans many blocks: (the project
    JSON file, the motion section a controller must end up booting)."""
    import json
    import random

    from firmware_emu import flash as fl
    from firmware_emu.motion.model import MotionPage, MotionSet, MotionStep
    from firmware_emu.motion.project_format import to_document
    from host import deploy as dp

    joints = list(range(1, 19))
    rng = random.Random(seed)
    ms = MotionSet(name, joints, {n: MotionPage(n, [MotionStep({j: rng.randrange(1024) for j in joints}, 0, 10)
                                                     for _ in range(3)], name=f"{name}{n}")
                                  for n in range(1, pages + 1)}, commands={"stand": 1})
    path = folder / f"{name}.json"
    path.write_text(json.dumps(to_document(ms)))
    return path, dp.image_sections(ms)[fl.SECTION_MOTION]

