"""`maslam run --procs N`: one mission over N processes in virtual time, meeting at window boundaries over Zenoh.

Why: a single-process mission runs every robot on one core. Here each process runs some robots' whole stacks
(controller, servos, IrDA link, phone, body, camera) and a replica of the static arena on its own virtual clock;
at every window boundary (`sim.mission.WINDOW_US`) each worker reports what its robots did in the window (where
they are, what their radios did, and once a simulated second what scoring needs), the coordinator merges every
report in robot order and sends the merged list back, and every process applies it the same way
(`Mission.apply_window`). The single-process mission runs the same windows with a `LocalExchange`, so for the
same seed both give the same metrics.json (tests/sim/test_lockstep.py).

The barrier is a pair of Zenoh keys under `maslam/lockstep/<run>`: `up/<proc>` (a worker's report) and `down`
(the coordinator's merged list, or the end). Every message is JSON sealed under the run's mission key
(bridge.auth) with the key expression as context; a message that does not open is dropped and counted. The
robots' radio sessions connect to the coordinator's session and Zenoh's gossip links them all; every process
waits until its sessions see every other robot session before the first window. Sessions listen on explicit
endpoints (loopback unless `allow_remote`), so the workers may run on other hosts (docs/speed.md).
"""

from __future__ import annotations

import contextlib
import json
import logging
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from bridge import zenoh_conf
from bridge.auth import Authenticator, MissionKey
from bridge.errors import UsageError
from sim.embodiment import error_log, pose_error_m
from sim.metrics import Judged, PhoneRecord

log = logging.getLogger(__name__)

PREFIX = "maslam/lockstep"
BARRIER_TIMEOUT_S = 300.0  # a worker's report may take long on a loaded host; a dead worker is noticed sooner
HELLO_PERIOD_S = 0.2


# -- what scoring needs of a robot run elsewhere

def robot_record(robot) -> dict:  # noqa: ANN001 - sim.mission.Robot
    """A robot's state for scoring, as JSON-able values (floats survive JSON exactly)."""
    rec = robot.hw.record()
    body = robot.embodiment
    grid = np.ascontiguousarray(rec.grid, dtype=np.uint8)
    return {"index": robot.index, "deployed_at_us": body.deployed_at_us, "gone": body.gone,
            "pose": list(body.body.pose) if body.body is not None else None,
            "path_length_m": body.path_length_m, "grid": grid.tobytes().hex(), "shape": list(grid.shape),
            "estimate": list(rec.estimate), "dead_reckoning": list(rec.dead_reckoning),
            "target": None if rec.target is None else list(rec.target),
            "stats": rec.stats, "cycles": rec.cycles}


@dataclass
class _Body:
    pose: tuple[float, float, float]


class RemoteRobot:
    """Another process's robot as the coordinator's scoring sees it: an `Embodiment`'s judged side, filled from
    its reports (the pose errors are computed here, from the same floats, as `Embodiment.judge` would)."""

    def __init__(self, spec) -> None:  # noqa: ANN001 - sim.assembly.RobotSpec
        self.index = spec.index
        self.name = spec.robot_name
        self.body: _Body | None = None
        self.gone = False
        self.deployed_at_us: int | None = None
        self.path_length_m = 0.0
        self.pose_errors = error_log()
        self.dr_errors = error_log()
        self.record = PhoneRecord.blank(spec.rows, spec.cols, spec.start_pose)

    @property
    def active(self) -> bool:
        return self.body is not None and not self.gone

    @property
    def embodiment(self) -> RemoteRobot:
        return self

    def update(self, rec: dict) -> None:
        self.deployed_at_us = rec["deployed_at_us"]
        self.gone = bool(rec["gone"])
        self.body = None if rec["pose"] is None else _Body(tuple(rec["pose"]))
        self.path_length_m = rec["path_length_m"]
        grid = np.frombuffer(bytes.fromhex(rec["grid"]), np.uint8).reshape(rec["shape"]).copy()
        self.record = PhoneRecord(grid, tuple(rec["estimate"]), tuple(rec["dead_reckoning"]),
                                  None if rec["target"] is None else tuple(rec["target"]),
                                  dict(rec["stats"]), dict(rec["cycles"]))

    def judge(self, estimate: tuple[float, float, float], dead_reckoning: tuple[float, float, float]) -> None:
        self.pose_errors.append(pose_error_m(estimate, self.body.pose))
        self.dr_errors.append(pose_error_m(dead_reckoning, self.body.pose))

    def judged(self) -> Judged:
        return Judged(self, self.record)


# -- where each robot runs, and how its radio session is reached

def robots_of(proc: int, procs: int, agents: int) -> list[int]:
    """Round robin: robot i runs in process i mod procs (the robots enter one after another, so each process
    gets its share of the deployed robot-seconds)."""
    return [i for i in range(agents) if i % procs == proc]


@dataclass(frozen=True)
class Placement:
    """Explicit endpoints for the robots' radio sessions of one process: each listens on `listen` (port 0: the
    OS picks) and connects to the coordinator's session; gossip completes the mesh."""

    listen: str
    hub: str
    allow_remote: bool = False

    def listen_for(self, index: int) -> str:
        return self.listen

    def connect_for(self, index: int) -> list[str]:
        return [self.hub]


# -- the barrier over Zenoh

class _Inbox:
    """Messages filed by Zenoh callbacks, taken by the run's thread."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.items: dict[tuple, dict] = {}

    def put(self, key: tuple, value: dict) -> None:
        with self.cond:
            self.items[key] = value
            self.cond.notify_all()

    def take(self, keys: list[tuple], what: str, timeout_s: float = BARRIER_TIMEOUT_S,
             alive=None) -> list[dict]:  # noqa: ANN001
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not all(k in self.items for k in keys):
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = [k for k in keys if k not in self.items]
                    raise UsageError(f"lockstep: {what} not received within {timeout_s:g} s (missing {missing})")
                if alive is not None:
                    alive()
                self.cond.wait(min(left, 1.0))
            return [self.items.pop(k) for k in keys]


class _Channel:
    """Sealed JSON messages on `PREFIX/<run>/...` keys."""

    def __init__(self, session: zenoh.Session, run: str, key: MissionKey) -> None:
        self.session = session
        self.base = f"{PREFIX}/{run}"
        self.auth = Authenticator(key)
        self.inbox = _Inbox()
        self._subs: list = []

    def subscribe(self, suffix: str, keyer) -> None:  # noqa: ANN001 - message -> inbox key
        def on_sample(sample: zenoh.Sample) -> None:
            where = str(sample.key_expr)
            data = self.auth.open(sample.payload.to_bytes(), where, where.encode())
            if data is None:
                log.warning("lockstep: dropped a message on %s (%s)", where, self.auth.last_drop)
                return
            try:
                message = json.loads(data)
                key = keyer(message)
            except (ValueError, KeyError, TypeError) as exc:
                log.warning("lockstep: dropped an unreadable message on %s: %s", where, exc)
                return
            self.inbox.put(key, message)

        self._subs.append(self.session.declare_subscriber(f"{self.base}/{suffix}", on_sample))

    def put(self, suffix: str, message: dict) -> None:
        key = f"{self.base}/{suffix}"
        data = json.dumps(message, separators=(",", ":")).encode()
        self.session.put(key, self.auth.seal(data, key.encode()), congestion_control=zenoh.CongestionControl.BLOCK)

    def close(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()


def _neighbours(session: zenoh.Session) -> set[str]:
    return {str(z) for z in session.info.peers_zid()}


def wait_sees(sessions: list[zenoh.Session], zids: list[str], timeout_s: float = 30.0) -> None:
    """Block until every one of `sessions` has a direct link to every other session in `zids` (a Zenoh peer does
    not forward between two others, so a frame put before the mesh is complete would be lost)."""
    deadline = time.monotonic() + timeout_s
    for s in sessions:
        own = str(s.info.zid())
        want = set(zids) - {own}
        while not want <= _neighbours(s):
            if time.monotonic() > deadline:
                raise UsageError(f"lockstep: session {own} does not see {sorted(want - _neighbours(s))} after "
                                 f"{timeout_s:g} s (are the listen endpoints reachable from every process?)")
            time.sleep(0.005)


class ZenohExchange:
    """The coordinator's side of the barrier (`Mission.exchange`): gathers the workers' reports, sends the merged
    list back, and at the end collects each worker's last word."""

    def __init__(self, channel: _Channel, procs: int, check_workers=None) -> None:  # noqa: ANN001
        self.channel = channel
        self.procs = procs
        self.window = 0
        self.check_workers = check_workers

    def gather(self, report: dict) -> list[dict]:
        self.window += 1
        others = self.channel.inbox.take([("up", self.window, p) for p in range(1, self.procs)],
                                         f"window {self.window} reports", alive=self.check_workers)
        return [report] + others

    def release(self, reports: list[dict], next_boundary_us: int, records: bool) -> None:
        # Positions and radio reports go back to every worker; the records are for the coordinator's scoring only.
        merged = [{k: v for k, v in r.items() if k != "records"} for r in reports]
        self.channel.put("down", {"window": self.window, "reports": merged, "next": next_boundary_us,
                                  "records": records})

    def finish(self, reports: list[dict]) -> list[dict]:
        self.channel.put("down", {"window": self.window, "end": True})
        return self.channel.inbox.take([("final", p) for p in range(1, self.procs)], "final reports",
                                       alive=self.check_workers)


def _up_key(message: dict) -> tuple:
    kind = message["kind"]
    if kind == "up":
        return ("up", int(message["window"]), int(message["proc"]))
    return (kind, int(message["proc"]))


# -- the mission's settings, as the coordinator sends them to a worker

def config_message(cfg) -> dict:  # noqa: ANN001 - sim.mission.MissionConfig
    if cfg.bus_tap or cfg.irda_tap or cfg.step_tap or cfg.recorder:
        raise UsageError("lockstep: taps and recorders run in one process only")
    faults = cfg.faults
    return {"arena": cfg.arena.to_text(), "agents": cfg.agents, "minutes": cfg.minutes, "seed": cfg.seed,
            "phone_mhz": cfg.phone_mhz, "particles": cfg.particles, "policy": cfg.policy,
            "deploy_interval_s": cfg.deploy_interval_s, "resampler": cfg.resampler, "links": cfg.links,
            "leave": dict(cfg.leave), "cover_minutes": cfg.cover_minutes,
            "features": None if cfg.features is None else sorted(cfg.features),
            "stop_when_covered": cfg.stop_when_covered,
            "faults": None if faults is None else [faults.irda_ber, faults.irda_burst_rate, faults.radio_loss]}


def config_from_message(message: dict):  # noqa: ANN201 - sim.mission.MissionConfig
    from sim.assembly import LinkFaults
    from sim.mission import MissionConfig
    from world.arena import parse_arena_text

    faults = message["faults"]
    return MissionConfig(
        arena=parse_arena_text(message["arena"], "<lockstep coordinator>"), agents=message["agents"],
        minutes=message["minutes"], seed=message["seed"], phone_mhz=message["phone_mhz"],
        particles=message["particles"], policy=message["policy"], deploy_interval_s=message["deploy_interval_s"],
        resampler=message["resampler"], links=message["links"], leave=dict(message["leave"]),
        cover_minutes=message["cover_minutes"],
        features=None if message["features"] is None else frozenset(message["features"]),
        stop_when_covered=message["stop_when_covered"], faults=None if faults is None else LinkFaults(*faults))


# -- the two roles

@contextlib.contextmanager
def coordinator(cfg, procs: int, key: MissionKey, listen: str = zenoh_conf.DEFAULT_LISTEN,  # noqa: ANN001
                allow_remote: bool = False, spawn: bool = True, run: str | None = None,
                announce: Callable[[str, str], None] | None = None):
    """The coordinator's mission (process 0's robots), ready to `run()`: opens the barrier session on `listen`,
    starts `procs - 1` local workers (`spawn`; otherwise waits for workers started by hand with `maslam worker`,
    telling `announce(endpoint, run)` what they must connect to),
    sends them the settings and waits until every robot's radio session sees every other one. Yields the
    Mission; every worker is ended and every session closed on the way out."""
    from sim.mission import Mission

    if not 2 <= procs <= cfg.agents:
        raise UsageError(f"--procs {procs}: need 2..{cfg.agents} (at most one process per robot)")
    run = run or f"run{cfg.seed}-{time.monotonic_ns() % 10**9}"
    settings = config_message(cfg)
    with contextlib.ExitStack() as stack:
        session = stack.enter_context(zenoh_conf.open_session(listen=listen, allow_remote=allow_remote))
        hub = zenoh_conf.first_locator(session)
        channel = _Channel(session, run, key)
        stack.callback(channel.close)
        channel.subscribe("up/*", _up_key)
        workers: list[subprocess.Popen] = []
        if spawn:
            key_dir = stack.enter_context(zenoh_conf.unix_socket_dir())
            key_file = key.write(Path(key_dir) / "mission.key")
            for p in range(1, procs):
                # -P: not the current folder first on sys.path (another checkout's `tools` would be imported);
                # a new session: Ctrl-C in a terminal reaches the coordinator only, which ends the workers.
                workers.append(subprocess.Popen(
                    [sys.executable, "-P", "-m", "tools.cli", "worker", "--connect", hub, "--run", run,
                     "--proc", str(p), "--key-file", str(key_file)], stdin=subprocess.DEVNULL,
                    start_new_session=True))
            stack.callback(_reap, workers)
        elif announce is not None:
            announce(hub, run)

        def check_workers() -> None:
            for w in workers:
                if w.poll() is not None and w.returncode != 0:
                    raise UsageError(f"lockstep: worker {w.args[w.args.index('--proc') + 1]} exited with "
                                     f"{w.returncode}")

        channel.inbox.take([("hello", p) for p in range(1, procs)], "the workers' hello", alive=check_workers)
        channel.put("down", {"window": -1, "settings": settings, "procs": procs, "hub": hub})
        exchange = ZenohExchange(channel, procs, check_workers)
        mission = Mission(cfg, local=robots_of(0, procs, cfg.agents), exchange=exchange,
                          placement=Placement(listen, hub, allow_remote), key=key)
        stack.callback(mission.close)
        ready = channel.inbox.take([("ready", p) for p in range(1, procs)], "the workers' robots",
                                   alive=check_workers)
        zids = [str(r.session.info.zid()) for r in mission.robots] + [z for m in ready for z in m["zids"]]
        channel.put("down", {"window": 0, "zids": zids})
        wait_sees([r.session for r in mission.robots], zids)
        channel.inbox.take([("linked", p) for p in range(1, procs)], "the workers' links", alive=check_workers)
        channel.put("down", {"window": 0, "go": True})
        try:
            yield mission
        except BaseException:
            # The run failed here (or was stopped before its end): the workers waiting at the barrier are told
            # to end now rather than waiting out their timeout.
            with contextlib.suppress(Exception):
                channel.put("down", {"window": exchange.window, "end": True})
            raise


def _reap(workers: list[subprocess.Popen]) -> None:
    for w in workers:
        try:
            w.wait(timeout=30)
        except subprocess.TimeoutExpired:
            log.warning("lockstep: worker pid %d did not end; terminating it", w.pid)
            w.terminate()
            w.wait(timeout=10)


def serve(connect: str, run: str, proc: int, key: MissionKey, listen: str = zenoh_conf.DEFAULT_LISTEN,
          allow_remote: bool = False) -> int:
    """A worker: joins the coordinator at `connect`, runs the robots it is given, window by window, until the
    coordinator ends the run. Returns the exit code."""
    from sim.mission import WINDOW_US, Mission
    from world.clock import US_PER_S

    with contextlib.ExitStack() as stack:
        session = stack.enter_context(zenoh_conf.open_session(listen=[], connect=connect, allow_remote=allow_remote))
        channel = _Channel(session, run, key)
        stack.callback(channel.close)
        channel.subscribe("down", lambda m: ("down", int(m["window"]), "go" if m.get("go") else
                                             "zids" if "zids" in m else ""))
        deadline = time.monotonic() + BARRIER_TIMEOUT_S
        while True:
            channel.put(f"up/{proc}", {"kind": "hello", "proc": proc})
            with channel.inbox.cond:
                channel.inbox.cond.wait_for(lambda: ("down", -1, "") in channel.inbox.items, HELLO_PERIOD_S)
                if ("down", -1, "") in channel.inbox.items:
                    break
            if time.monotonic() > deadline:
                raise UsageError(f"lockstep worker {proc}: no coordinator at {connect}")
        (hello,) = channel.inbox.take([("down", -1, "")], "the settings")
        cfg = config_from_message(hello["settings"])
        procs = int(hello["procs"])
        mission = Mission(cfg, local=robots_of(proc, procs, cfg.agents), key=key,
                          placement=Placement(listen, hello["hub"], allow_remote))
        stack.callback(mission.close)
        channel.put(f"up/{proc}", {"kind": "ready", "proc": proc,
                                   "zids": [str(r.session.info.zid()) for r in mission.robots]})
        (zids,) = channel.inbox.take([("down", 0, "zids")], "the robots' sessions")
        wait_sees([r.session for r in mission.robots], zids["zids"])
        channel.put(f"up/{proc}", {"kind": "linked", "proc": proc})
        channel.inbox.take([("down", 0, "go")], "the start")
        mission.start_clock()
        boundary = min(WINDOW_US, int(cfg.minutes * 60 * US_PER_S))  # as Mission._run's first window
        records = True
        window = 0
        while True:
            mission.clock.run_before(boundary)
            window += 1
            channel.put(f"up/{proc}", {"kind": "up", "window": window, "proc": proc,
                                       **mission.window_report(records)})
            (down,) = channel.inbox.take([("down", window, "")], f"window {window}")
            if down.get("end"):
                channel.put(f"up/{proc}", {"kind": "final", "proc": proc, **mission.final_report()})
                break
            mission.apply_window(down["reports"], boundary)
            boundary, records = int(down["next"]), bool(down["records"])
    return 0
