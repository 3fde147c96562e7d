"""A mission split over OS processes: one `maslam world`, two `maslam robot`s, Zenoh on loopback, wall time.

Every process is started with subprocess (never fork after zenoh.open) and killed in `finally`; the Zenoh sessions
live inside them, so a process that exited has closed its session. Timeouts below are hang guards only.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import pytest

from helpers import REPO, with_key
from sim.mission import Mission, MissionConfig
from world.arena import load_arena

GUARD_S = 90.0


class Proc:
    """A `maslam` subprocess whose stdout lines are collected by a reader thread (so pipes never fill up)."""

    def __init__(self, *args: str) -> None:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        self.args = args
        self.popen = subprocess.Popen(
            # Not `-m tools.cli`: as __main__ its UsageError would be a different class from tools.cli.UsageError.
            [sys.executable, "-c", "import sys; from tools.cli import main; sys.exit(main())", *with_key(args)],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self.lines: list[str] = []
        self.err: list[str] = []
        self._threads = [threading.Thread(target=self._read, args=(self.popen.stdout, self.lines), daemon=True),
                         threading.Thread(target=self._read, args=(self.popen.stderr, self.err), daemon=True)]
        for t in self._threads:
            t.start()

    @staticmethod
    def _read(stream, into: list[str]) -> None:
        for line in stream:
            into.append(line.rstrip("\n"))

    def wait_line(self, prefix: str, timeout: float = GUARD_S) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            hits = [line for line in self.lines if line.startswith(prefix)]
            if hits:
                return hits[0]
            if self.popen.poll() is not None and not any(t.is_alive() for t in self._threads):
                break
            time.sleep(0.01)
        raise AssertionError(f"{self.args[0]}: no line {prefix!r}; stdout {self.lines}, stderr {self.err[-20:]}")

    def wait(self, timeout: float = GUARD_S) -> int:
        code = self.popen.wait(timeout=timeout)
        for t in self._threads:
            t.join(timeout=5)
        return code

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
        self.wait(timeout=10)
        self.popen.stdout.close()
        self.popen.stderr.close()


@contextlib.contextmanager
def launcher():
    """`start(*args) -> Proc`; every process still running at the end is killed, and all are reaped."""
    procs: list[Proc] = []

    def start(*args: str) -> Proc:
        p = Proc(*args)
        procs.append(p)
        return p

    try:
        yield start
    finally:
        for p in procs:
            p.stop()
    assert all(p.popen.returncode is not None for p in procs)


@pytest.fixture
def maslam():
    with launcher() as start:
        yield start


@contextlib.contextmanager
def short_socket_dir():
    """Short paths: a unix socket path must fit in 108 bytes, pytest's tmp_path may not."""
    path = Path(tempfile.mkdtemp(prefix="mw-"))
    try:
        yield path
    finally:
        for f in path.iterdir():
            with contextlib.suppress(OSError):
                f.unlink()
        path.rmdir()


@pytest.fixture
def socket_dir():
    with short_socket_dir() as path:
        yield path


@pytest.fixture(scope="module")
def single_process_metrics() -> dict:
    """What `maslam run` writes, for the key comparison (a short run: only the keys matter)."""
    mission = Mission(MissionConfig(arena=load_arena("arena1"), agents=2, minutes=0.02, seed=0))
    try:
        return mission.run()
    finally:
        mission.close()


def key_set(metrics: dict) -> tuple[set, set]:
    return set(metrics), {k for r in metrics["per_robot"] for k in r}


@pytest.fixture(scope="module")
def missions(tmp_path_factory):
    """Two wall-time missions at once (they take real minutes, so they overlap to keep CI short), in two realms:

    "full": peers on a unix socket: a world, robots alpha and beta, and a third robot gamma that finds the
    mission full. 60 s, because the second robot enters only when the first has left the start cell (~20-28 s in a
    single process, later on a loaded box) and must still finish a motion.
    "kill": the multi-host layout on loopback, everything a Zenoh client of one `maslam router`: a world, robot
    doomed (SIGKILLed 4 s after it is deployed) and robot survivor.
    """
    out = tmp_path_factory.mktemp("missions")
    with short_socket_dir() as sockets, launcher() as start:
        full_ep = f"unixsock-stream/{sockets / 'full.sock'}"
        full = {"out": out / "full", "endpoint": full_ep}
        kill = {"out": out / "kill"}
        router = start("router", "--listen", "tcp/127.0.0.1:0")
        full["world"] = start("world", "--listen", full_ep, "--agents", "2", "--minutes", "1", "--seed", "0",
                              "--out", str(full["out"]), "--no-video", "--realm", "full")
        kill_ep = kill["endpoint"] = router.wait_line("tcp/127.0.0.1:", timeout=30)
        client = ("--mode", "client", "--connect", kill_ep, "--realm", "kill")
        kill["world"] = start("world", "--agents", "2", "--minutes", "0.25", "--seed", "1", "--out", str(kill["out"]),
                              "--no-video", "--deploy-interval", "2", *client)
        full["listening"] = full["world"].wait_line("unixsock-stream/", timeout=30)
        full["robots"] = [start("robot", "--name", n, "--connect", full_ep, "--realm", "full")
                          for n in ("alpha", "beta")]
        kill["doomed"] = start("robot", "--name", "doomed", *client)
        full["joined"] = {r.wait_line("JOINED", timeout=30).split()[1] for r in full["robots"]}
        full["extra"] = start("robot", "--name", "gamma", "--connect", full_ep, "--realm", "full")
        kill["doomed"].wait_line("DEPLOYED", timeout=30)
        kill["survivor"] = start("robot", "--name", "survivor", *client)
        kill["survivor"].wait_line("JOINED", timeout=30)
        time.sleep(4.0)  # the doomed robot walks and reports for a while
        kill["doomed"].popen.send_signal(signal.SIGKILL)
        kill["router"] = router
        yield full, kill


# The quick tests come first and take `missions`: they run while the two long missions play in the background.


def test_bad_arguments_exit_2_with_the_reason(missions, maslam):
    cases = [
        (("world", "--listen", "tcp/192.0.2.1:7447"), "is not loopback"),
        (("world", "--listen", "carrier-pigeon/x"), "unknown protocol 'carrier-pigeon'"),
        (("world",), "--listen ENDPOINT is required"),
        (("world", "--mode", "client", "--listen", "tcp/127.0.0.1:0"), "does not listen"),
        (("world", "--listen", "tcp/127.0.0.1:0", "--realm", "a/b"), "realm 'a/b'"),
        (("world", "--listen", "tcp/127.0.0.1:0", "--arena", "no-such-arena"), "no-such-arena"),
        (("robot", "--name", "no spaces", "--connect", "tcp/127.0.0.1:7447"), "robot name 'no spaces'"),
        (("robot", "--name", "r1", "--connect", "tcp/127.0.0.1:http"), "port 'http'"),
        (("robot", "--name", "r1", "--mode", "client", "--listen", "tcp/127.0.0.1:0", "--connect",
          "tcp/127.0.0.1:7447"), "does not listen"),
    ]
    procs = [maslam(*argv) for argv, _ in cases]
    for (argv, reason), p in zip(cases, procs, strict=True):
        assert p.wait(timeout=30) == 2, (argv, p.err)
        assert any("error" in line and reason in line for line in p.err), (argv, reason, p.err)


def test_sigterm_ends_worlds_and_robots_cleanly(missions, maslam, socket_dir, tmp_path):
    """A world waiting for robots, a world mid-mission (scored as far as it got) and a robot waiting for a world
    all stop on SIGTERM with exit 143; the mid-mission world's robot is sent END and stops too (exit 0). A robot
    stopped by SIGTERM says BYE, and the world notes it left."""
    idle_ep, busy_ep = (f"unixsock-stream/{socket_dir / n}" for n in ("idle.sock", "busy.sock"))
    idle = maslam("world", "--listen", idle_ep, "--realm", "idle", "--no-video", "--out", str(tmp_path / "idle"))
    busy = maslam("world", "--listen", busy_ep, "--realm", "busy", "--no-video", "--out", str(tmp_path / "busy"),
                  "--agents", "2")
    lonely = maslam("robot", "--name", "lonely", "--connect", f"unixsock-stream/{socket_dir / 'nobody.sock'}",
                    "--realm", "idle")
    idle.wait_line("unixsock-stream/", timeout=30)
    busy.wait_line("unixsock-stream/", timeout=30)
    worker = maslam("robot", "--name", "worker", "--connect", busy_ep, "--realm", "busy")
    worker.wait_line("DEPLOYED", timeout=30)
    quitter = maslam("robot", "--name", "quitter", "--connect", busy_ep, "--realm", "busy")
    quitter.wait_line("JOINED", timeout=30)
    lonely.wait_line("HELLO", timeout=30)
    quitter.popen.send_signal(signal.SIGTERM)
    assert quitter.wait(timeout=30) == 143, quitter.err[-10:]  # 128 + SIGTERM: it was stopped, cleanly
    assert any("interrupted by SIGTERM" in line for line in quitter.err), quitter.err
    time.sleep(1.0)
    for p in (idle, busy, lonely):
        p.popen.send_signal(signal.SIGTERM)
    for p in (idle, busy, lonely):  # a generous bound: a clean-clone CI run on a slow day saw lonely take over 30 s
        try:
            code = p.wait(timeout=90)
        except subprocess.TimeoutExpired:
            p.popen.kill()
            p.wait(timeout=10)
            raise AssertionError(f"{p.args}: still running 90 s after SIGTERM; stderr {p.err[-20:]}") from None
        assert code == 143, (p.args, p.err[-10:])
    assert worker.wait(timeout=30) == 0, worker.err[-10:]  # ended by the world's END, not by a signal
    assert idle.wait_line("stopped before any robot joined")
    assert worker.wait_line("DONE")
    assert any("quitter left the mission (said goodbye)" in line for line in busy.err), busy.err
    metrics = json.loads((tmp_path / "busy" / "metrics.json").read_text())
    assert 1.0 < metrics["sim_seconds"] < 60.0, "scored as far as it got, not the 5 minutes asked for"
    assert metrics["interrupted"] is True
    assert [r["name"] for r in metrics["per_robot"]] == ["worker", "quitter"]
    assert metrics["per_robot"][0]["frames_offered"] > 0


def test_a_frozen_robot_is_switched_off_after_its_lease_and_the_world_goes_on(missions, maslam, socket_dir,
                                                                              tmp_path):
    """SIGSTOP keeps the robot's sockets open: only its (here 1 s) Zenoh lease reveals it; the world never waits."""
    endpoint = f"unixsock-stream/{socket_dir / 'frozen.sock'}"
    world = maslam("world", "--listen", endpoint, "--realm", "frozen", "--no-video", "--out", str(tmp_path / "out"),
                   "--agents", "1", "--minutes", "0.15")
    world.wait_line("unixsock-stream/", timeout=30)
    sleepy = maslam("robot", "--name", "sleepy", "--connect", endpoint, "--realm", "frozen", "--lease-ms", "1000")
    sleepy.wait_line("DEPLOYED", timeout=30)
    time.sleep(1.0)
    sleepy.popen.send_signal(signal.SIGSTOP)
    try:
        assert world.wait(timeout=60) == 0, world.err[-10:]
    finally:
        sleepy.popen.send_signal(signal.SIGCONT)
    assert any("sleepy left the mission (its process is gone)" in line for line in world.err), world.err
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["sim_seconds"] == 9.0 and metrics["wall_seconds"] < 30.0, "the mission kept its own time"
    assert metrics["per_robot"][0]["deployed_at_s"] == 0.0


def test_two_robot_processes_and_a_world_complete_a_scored_mission(missions, single_process_metrics):
    full, _ = missions
    world, robots, out = full["world"], full["robots"], full["out"]
    assert full["listening"] == full["endpoint"]  # the world tells where it listens
    assert full["joined"] == {"alpha", "beta"}
    # The third robot found the mission full: refused with the reason, exit 1, and the world carried on.
    assert full["extra"].wait(timeout=30) == 1
    assert any("full" in line for line in full["extra"].err), full["extra"].err

    assert world.wait() == 0, world.err[-20:]
    for r in robots:
        assert r.wait(timeout=30) == 0, r.err[-20:]  # END from the world: final report, BYE, clean exit
        assert r.wait_line("DONE")

    metrics = json.loads((out / "metrics.json").read_text())
    assert key_set(metrics) == key_set(single_process_metrics), "scored like `maslam run`"
    assert metrics["agents"] == 2 and metrics["sim_seconds"] == 60.0 and metrics["wall_seconds"] >= 60.0
    assert 0 < metrics["accuracy_score"] <= metrics["accuracy_max"] == 256
    assert 0 < metrics["coverage"] <= 1 and metrics["clusters_found"] >= 1
    curve = metrics["coverage_curve"]
    assert 55 <= len(curve) <= 60 and all(0 <= c <= 1 for _, c in curve)
    per = {r["name"]: r for r in metrics["per_robot"]}
    assert set(per) == {"alpha", "beta"}
    for r in per.values():
        assert r["deployed_at_s"] is not None, "both robots entered the arena"
        assert r["commands"] > 0 and r["motions_done"] > 0, "the phone drove the controller over IrDA"
        assert r["frames_processed"] > 0 and r["frames_offered"] >= r["frames_processed"]
        assert r["team_bytes_sent"] > 0, "team messages went between the robot processes over L2CAP/Zenoh"
        assert 0 <= r["accuracy_score"] <= 256 and r["cycles"]
        assert r["pose_error_m"] is not None and r["pose_error_m"] < 1.0
    first, second = sorted(per.values(), key=lambda r: r["deployed_at_s"])
    assert first["deployed_at_s"] == 0.0 and second["deployed_at_s"] >= 5.0, "sequential deployment"
    assert first["path_length_m"] > 0
    image = cv2.imread(str(out / "map.png"))
    assert image is not None and image.shape[1] > image.shape[0] * 2
    assert "maslam, 2 robot(s), arena1" in "\n".join(world.lines)


def test_a_killed_robot_does_not_stop_the_world_and_all_runs_through_a_router(missions):
    _, kill = missions
    world, doomed, survivor = kill["world"], kill["doomed"], kill["survivor"]
    assert doomed.wait(timeout=10) == -signal.SIGKILL
    # The survivor enters once the start cell is free (the doomed robot walks out of it first, or its body is
    # removed when it dies), and the mission runs to its end.
    survivor.wait_line("DEPLOYED", timeout=30)
    assert world.wait() == 0, world.err[-20:]
    assert survivor.wait(timeout=30) == 0, survivor.err[-20:]
    assert any("doomed left the mission" in line for line in world.err)
    metrics = json.loads((kill["out"] / "metrics.json").read_text())
    per = {r["name"]: r for r in metrics["per_robot"]}
    assert per["doomed"]["deployed_at_s"] == 0.0
    assert per["doomed"]["frames_processed"] > 0, "its reports before dying still count"
    # sequential deployment: not before the --deploy-interval of 2 s
    assert per["survivor"]["deployed_at_s"] >= 2.0 and per["survivor"]["commands"] > 0
    assert len(metrics["coverage_curve"]) >= 13
    assert kill["router"].popen.poll() is None, "the router routed for every client and is still up"
