"""A mission of the dissertation's LiDAR robots in the humanoids' world: same arenas, deployment, clock and score.

Each robot is a differential-drive body (`world.diff_drive`) carrying a 360-degree LiDAR (`world.lidar`) and its
computer (`lidar_app.robot.LidarRobot`: lines, EKF-SLAM, map, exploration), ticked every 100 ms on one
`VirtualClock`. They enter from the start cell one after another, like the humanoids, so their maps share one
origin; each draws from its own streams (`sim.streams`). Their disc bodies cannot pass through each other (the
humanoids' rule: a step that would bring two closer than touching is cut short).

At deployment each robot's radio comes on: a `BluetoothDevice` on its own Zenoh session (unix sockets, like the
humanoids' in `sim.mission`), every envelope sealed under the mission key (`bridge.auth`), one channel per
teammate (`MeshLinks`) on the LiDAR team PSM. Once a second a robot sends the walls of its EKF
(`lidar_app.team`), and merges what it receives into its map. The team map is the merge of their maps, scored
like the humanoids' (`world.score`). `share_walls=False` keeps the radios off (the measured gain of sharing).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bridge import zenoh_conf
from bridge.auth import Authenticator, MissionKey
from bridge.l2cap import BluetoothDevice, SduReceived
from bridge.l2cap.mesh import MeshLinks
from bridge.world_link import robot_bdaddr
from lidar_app import team
from lidar_app.ekf_slam import EkfParams, UpdateMode, motion, wrap
from lidar_app.explore import Strategy
from lidar_app.robot import CONTROL_PERIOD_US, LidarRobot, LidarRobotConfig
from sim import report
from sim.assembly import robot_name
from sim.streams import robot_streams
from world.arena import Arena
from world.clock import US_PER_S, VirtualClock
from world.diff_drive import DiffDrive
from world.lidar import Lidar, LidarConfig
from world.score import score_map, team_map

log = logging.getLogger(__name__)

SAMPLE_PERIOD_US = 1_000_000
START_CLEAR_M = 0.3  # the next robot enters once every robot is this far from the start cell's centre


@dataclass
class LidarRobotState:
    name: str
    index: int
    body: DiffDrive | None = None
    brain: LidarRobot | None = None
    deployed_at_us: int | None = None
    odometry: tuple[float, float, int] = (0.0, 0.0, 0)
    dead_reckoning: np.ndarray | None = None
    pose_errors: list[float] = field(default_factory=list)
    dr_errors: list[float] = field(default_factory=list)
    scan: np.ndarray | None = None  # the last scan's returns, robot frame (for the pictures)
    # the true pose the brain's estimate is of: where the scan was taken, before the step it then commanded
    estimated_truth: tuple[float, float, float] | None = None
    radio: BluetoothDevice | None = None
    mesh: MeshLinks | None = None
    sent: int = 0          # wall messages sent (SDUs, one per teammate channel)
    bytes_sent: int = 0    # their bytes (L2CAP payload)
    received: int = 0      # wall messages received and decoded
    bad: int = 0           # received SDUs that were not wall messages (dropped)


class LidarMission:
    """`agents` LiDAR robots for `minutes` of simulated time; `run()` returns metrics.json's dict."""

    def __init__(self, arena: Arena, agents: int = 2, minutes: float = 5.0, seed: int = 0,
                 deploy_interval_s: float = 5.0, config: LidarRobotConfig | None = None,
                 share_walls: bool = True, video_path: Path | None = None) -> None:
        if agents < 1:
            raise ValueError(f"agents must be >= 1, got {agents}")
        self.arena, self.agents, self.minutes, self.seed = arena, agents, minutes, seed
        self.deploy_interval_s = deploy_interval_s
        self.config = config or LidarRobotConfig()
        self.lidar = Lidar(arena, LidarConfig(max_range_m=self.config.sensor_range_m))
        self.clock = VirtualClock()
        self.robots = [LidarRobotState(robot_name(i), i) for i in range(agents)]
        self._sensor_rngs = [robot_streams(seed, i).generator("lidar") for i in range(agents)]
        self.coverage_curve: list[tuple[float, float]] = []
        self.time_to_cover_s: float | None = None
        self.share_walls = share_walls and agents > 1
        self.video = report.MapVideo(video_path) if video_path is not None else None  # one frame per sample
        self.stack = contextlib.ExitStack()  # sessions and the socket folder, closed in reverse order (close())
        self._dir: Path | None = None
        self.realm = f"lidar{seed}"
        # A fresh random key per run (never from the seeded streams): it changes only the envelopes' trailers.
        self.key = MissionKey.generate()

    # -- the radio: robot 0 listens on a unix socket, each later one connects to those before it (sim.mission)
    def _switch_radio_on(self, r: LidarRobotState) -> None:
        if self._dir is None:
            self._dir = self.stack.enter_context(zenoh_conf.unix_socket_dir())
        endpoint = f"unixsock-stream/{self._dir / f'lidar{r.index}.sock'}"
        connect = [f"unixsock-stream/{self._dir / f'lidar{j}.sock'}" for j in range(r.index)]
        session = self.stack.enter_context(zenoh_conf.open_session(listen=endpoint, connect=connect))
        r.radio = BluetoothDevice(r.name, robot_bdaddr(r.index), session, clock=self.clock,
                                  distance_m=self._distance, seed=robot_streams(self.seed, r.index).int_seed("radio"),
                                  realm=self.realm, auth=Authenticator(self.key))
        r.mesh = MeshLinks(r.radio, psm=team.LIDAR_TEAM_PSM)

    def _distance(self, addr_a: str, addr_b: str) -> float:
        bodies = {robot_bdaddr(r.index): r.body for r in self.robots if r.body is not None}
        a, b = bodies.get(addr_a), bodies.get(addr_b)
        if a is None or b is None:
            return 1e9
        return math.hypot(a.pose[0] - b.pose[0], a.pose[1] - b.pose[1])

    def _radio_tick(self, r: LidarRobotState, now_us: int) -> None:
        """Teammates' walls in (merged into the map), and once a second this robot's walls out."""
        for ev in r.mesh.poll():
            if isinstance(ev, SduReceived):
                try:
                    msg = team.decode(ev.data)
                except team.WallMessageError as exc:
                    r.bad += 1
                    log.warning("%s: dropped a message from %s: %s", r.name, ev.channel.peer, exc)
                    continue
                r.received += 1
                r.brain.receive(msg.sender, msg.segments)
        if (now_us - r.deployed_at_us) % team.SHARE_PERIOD_US == 0 and r.mesh.open_channels:
            for sdu in team.encode(r.index, r.sent, r.brain.own_segments()):
                copies = r.mesh.broadcast(sdu)
                r.sent += copies
                r.bytes_sent += copies * len(sdu)

    def close(self) -> None:
        """Radios off, every Zenoh session closed, the socket folder removed (also after a failed run)."""
        for r in self.robots:
            if r.radio is not None:
                with contextlib.suppress(Exception):
                    r.radio.close()
                r.radio = r.mesh = None
        self.stack.close()

    def _deploy(self, r: LidarRobotState, now_us: int) -> None:
        streams = robot_streams(self.seed, r.index)
        cfg = self.config
        r.body = DiffDrive(self.arena, streams.generator("body"), v_max=cfg.v_max, omega_max=cfg.omega_max)
        r.brain = LidarRobot(r.name, self.arena.rows, self.arena.cols, self.arena.cell_m, r.body.pose, cfg,
                             streams.generator("lidar_computer"), r.body.noise.sigmas)
        r.deployed_at_us = now_us
        r.dead_reckoning = np.array(r.body.pose)
        if self.share_walls:
            self._switch_radio_on(r)

    def _start_free(self) -> bool:
        sx, sy, _ = self.arena.start_pose()
        return all(math.hypot(r.body.pose[0] - sx, r.body.pose[1] - sy) > START_CLEAR_M
                   for r in self.robots if r.body is not None)

    def _tick(self) -> None:
        now = self.clock.now_us
        for r in self.robots:
            if r.body is None and now >= r.index * self.deploy_interval_s * US_PER_S and self._start_free():
                self._deploy(r, now)
        active = [r for r in self.robots if r.body is not None]
        for r in active:
            scan = self.lidar.scan(r.body.pose, self._sensor_rngs[r.index])
            r.scan, r.estimated_truth = scan, r.body.pose
            others = [(o.body.pose[0], o.body.pose[1]) for o in active if o is not r]
            v_odo, w_odo, dt_us = r.odometry
            v, w = r.brain.tick(now, v_odo, w_odo, dt_us, scan.angles, scan.ranges, others)
            if r.mesh is not None:
                self._radio_tick(r, now)
            odo = r.body.step(CONTROL_PERIOD_US, v, w, others)
            r.odometry = (odo.v, odo.omega, odo.dt_us)
            r.dead_reckoning = _dead_reckon(r.dead_reckoning, odo.v, odo.omega, odo.dt_us)

    def _sample(self) -> None:
        t = self.clock.now_s
        grids = [r.brain.map() for r in self.robots if r.brain is not None]
        if grids:
            coverage = score_map(team_map(grids), self.arena).coverage
            self.coverage_curve.append((t, coverage))
            if coverage >= 1.0 and self.time_to_cover_s is None:
                self.time_to_cover_s = t
        if self.video is not None and grids:
            self.video.add(report.render_maps(self.arena, self.map_views()))
        for r in self.robots:
            if r.body is not None:
                x, y, _ = r.body.pose
                ex, ey, _ = r.brain.pose
                tx, ty, _ = r.estimated_truth  # the body has moved one step since the brain's estimate
                r.pose_errors.append(math.hypot(ex - tx, ey - ty))
                r.dr_errors.append(math.hypot(r.dead_reckoning[0] - x, r.dead_reckoning[1] - y))

    def run(self, progress: bool = False) -> dict:
        end_us = int(self.minutes * 60 * US_PER_S)
        self.clock.every(CONTROL_PERIOD_US, self._tick)
        self.clock.every(SAMPLE_PERIOD_US, self._sample, start_us=SAMPLE_PERIOD_US)
        seconds = int(math.ceil(end_us / US_PER_S))
        try:
            with tqdm(total=seconds, unit="sim s", disable=not progress, leave=False, desc="lidar mission") as bar:
                for s in range(1, seconds + 1):
                    self.clock.run_until(min(s * US_PER_S, end_us))
                    bar.update(1)
        finally:
            self.close()
            if self.video is not None:
                self.video.close()
        return self.metrics()

    def grid(self, r: LidarRobotState) -> np.ndarray:
        return r.brain.map() if r.brain is not None else np.zeros((self.arena.rows, self.arena.cols), np.uint8)

    def metrics(self) -> dict:
        team = score_map(team_map([self.grid(r) for r in self.robots]), self.arena)
        per_robot = []
        for r in self.robots:
            own = score_map(self.grid(r), self.arena)
            per_robot.append({
                "name": r.name,
                "accuracy_score": own.accuracy_score,
                "coverage": own.coverage,
                "pose_error_m": round(r.pose_errors[-1], 4) if r.pose_errors else None,
                "mean_pose_error_m": round(float(np.mean(r.pose_errors)), 4) if r.pose_errors else None,
                "dead_reckoning_error_m": round(float(np.mean(r.dr_errors)), 4) if r.dr_errors else None,
                "path_length_m": round(r.body.distance_m, 3) if r.body is not None else 0.0,
                "deployed_at_s": None if r.deployed_at_us is None else r.deployed_at_us / US_PER_S,
                "walls": r.brain.ekf.n_walls if r.brain is not None else 0,
                "bumps": r.body.bumps if r.body is not None else 0,
                "stalls": r.brain.stalls if r.brain is not None else 0,
                "wall_messages_sent": r.sent, "wall_messages_received": r.received, "wall_messages_bad": r.bad,
                "team_bytes_sent": r.bytes_sent,
                "teammate_walls": len(r.brain.team.walls) if r.brain is not None else 0,
            })
        return {
            "arena": self.arena.name, "agents": self.agents, "seed": self.seed, "robot": "lidar",
            # sim.experiment's table labels a row by method and policy: the LiDAR robot is its own method, and
            # its exploration the policy ("paper" is the paper's frontier rule, as for the humanoids)
            "method": "lidar", "policy": "paper" if self.config.explore is Strategy.FRONTIER else str(
                self.config.explore.value),
            "explore": str(self.config.explore.value), "share_walls": self.share_walls,
            "sim_seconds": self.minutes * 60, "wall_seconds": None,
            **team.as_dict(), "time_to_cover_s": self.time_to_cover_s, "cover_horizon_s": self.minutes * 60,
            "coverage_curve": [[t, round(c, 4)] for t, c in self.coverage_curve], "per_robot": per_robot,
        }

    def map_views(self) -> list[dict]:
        """What sim.report draws for each robot: its map, estimated and true pose (the bearing arrows), and, the
        dissertation's window, its last scan (placed with the estimated pose), its walls and its teammates'."""
        views = []
        for r in self.robots:
            view = {"name": r.name, "grid": self.grid(r), "estimate": None, "truth": None, "target": None}
            if r.brain is not None:
                x, y, th = r.brain.pose
                view.update(estimate=(x, y, th), truth=r.estimated_truth, walls=r.brain.own_segments(),
                            team_walls=r.brain.team.segments())
                if r.scan is not None:
                    pts = r.scan.points()
                    c, s = math.cos(th), math.sin(th)
                    view["scan"] = np.column_stack((x + c * pts[:, 0] - s * pts[:, 1],
                                                    y + s * pts[:, 0] + c * pts[:, 1]))
            views.append(view)
        return views

    @property
    def has_video(self) -> bool:
        return self.video is not None and self.video.frames > 0

    def write_outputs(self, out: Path, metrics: dict) -> None:
        """metrics.json, map.png (the last frame of map.mp4, when there is one) and coverage.png."""
        out = Path(out)
        report.write_json(out / "metrics.json", metrics)
        report.write_png(out / "map.png", report.render_maps(self.arena, self.map_views()))
        report.write_png(out / "coverage.png", report.coverage_plot(
            {"team": self.coverage_curve}, f"coverage, {self.agents} LiDAR robot(s), {self.arena.name}"))


def _dead_reckon(pose: np.ndarray, v: float, omega: float, dt_us: int) -> np.ndarray:
    """The encoders alone, integrated with the same kinematic model the EKF predicts with."""
    delta, _, _ = motion(pose, v, omega, dt_us / 1e6)
    return pose + delta


@dataclass
class RunResult:
    arena: str
    seed: int
    explore: str
    sim_seconds: float
    wall_seconds: float
    mean_pose_error_m: float
    final_pose_error_m: float
    mean_dead_reckoning_error_m: float
    final_dead_reckoning_error_m: float
    mean_heading_error_deg: float
    mean_nees: float
    walls: int
    accuracy_score: int
    blank_map_score: int
    coverage: float
    time_to_cover_s: float | None
    bumps: int
    stalls: int
    distance_m: float

    def as_dict(self) -> dict:
        return asdict(self)


def run_lidar_robot(arena: Arena, seconds: float, seed: int, config: LidarRobotConfig | None = None,
                    lidar_config: LidarConfig | None = None) -> RunResult:
    """One LiDAR robot deployed at the arena's start pose, closed loop for `seconds` of simulated time."""
    config = config or LidarRobotConfig()
    lidar = Lidar(arena, lidar_config or LidarConfig(max_range_m=config.sensor_range_m))
    streams = robot_streams(seed, 0)
    body = DiffDrive(arena, streams.generator("body"), v_max=config.v_max, omega_max=config.omega_max)
    sensor_rng = streams.generator("lidar")
    robot = LidarRobot("L1", arena.rows, arena.cols, arena.cell_m, body.pose, config,
                       streams.generator("lidar_computer"), body.noise.sigmas)
    dead = np.array(body.pose)
    start = time.perf_counter()
    ticks = int(round(seconds * 1e6 / CONTROL_PERIOD_US))
    err, dead_err, head_err, nees = [], [], [], []
    time_to_cover = None
    v_odo = w_odo = 0.0
    dt_us = 0
    for k in range(ticks + 1):
        now_us = k * CONTROL_PERIOD_US
        scan = lidar.scan(body.pose, sensor_rng)
        v, w = robot.tick(now_us, v_odo, w_odo, dt_us, scan.angles, scan.ranges)
        truth = np.array(body.pose)
        e = truth - robot.ekf.mu[:3]
        e[2] = wrap(e[2])
        err.append(math.hypot(e[0], e[1]))
        head_err.append(abs(math.degrees(e[2])))
        dead_err.append(math.hypot(*(truth[:2] - dead[:2])))
        cov = robot.ekf.sigma[:3, :3]
        if np.linalg.det(cov) > 0:
            nees.append(float(e @ np.linalg.solve(cov, e)))
        if time_to_cover is None and k % 10 == 0:
            if score_map(robot.map(), arena).coverage >= 1.0:
                time_to_cover = now_us / 1e6
        if k == ticks:
            break
        odo = body.step(CONTROL_PERIOD_US, v, w)
        v_odo, w_odo, dt_us = odo.v, odo.omega, odo.dt_us
        delta, _, _ = motion(dead, v_odo, w_odo, dt_us / 1e6)
        dead = dead + delta
    score = score_map(robot.map(), arena)
    return RunResult(arena.name, seed, str(config.explore), seconds, time.perf_counter() - start,
                     float(np.mean(err)), err[-1], float(np.mean(dead_err)), dead_err[-1],
                     float(np.mean(head_err)), float(np.mean(nees)) if nees else math.nan, robot.ekf.n_walls,
                     score.accuracy_score, score.blank_map_score, score.coverage, time_to_cover, body.bumps,
                     robot.stalls, body.distance_m)


def main(argv: list[str] | None = None) -> int:
    from world.arena_gen import arena_specs, load_arena_spec

    parser = argparse.ArgumentParser(prog="python -m sim.lidar_mission", description="One LiDAR robot per arena and "
                                     "seed, closed loop: pose error against dead reckoning, map score.")
    parser.add_argument("--arenas", default="arena1,arena2,arena3",
                        help="names, files or generated:N[:SIZE] (as maslam experiment)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--minutes", type=float, default=5.0)
    parser.add_argument("--explore", default="frontier", choices=[s.value for s in Strategy])
    parser.add_argument("--update", default=EkfParams().update.value, choices=[m.value for m in UpdateMode])
    parser.add_argument("--gate", type=float, default=None, help="Mahalanobis gate (chi2, 2 dof); default off")
    parser.add_argument("--team", type=int, default=0, metavar="N",
                        help="instead: a team of N robots per arena and seed (LidarMission), time to cover")
    parser.add_argument("--no-share", action="store_true", help="--team: radios off, no wall sharing")
    args = parser.parse_args(argv)
    args.arenas = ",".join(arena_specs(args.arenas))
    config = LidarRobotConfig(explore=Strategy(args.explore),
                              ekf=EkfParams(update=UpdateMode(args.update), gate_chi2=args.gate))
    if args.team:
        return _team_table(args, config)
    print("arena   seed  pose err mean/final (m)  dead reck. mean/final (m)  ratio  NEES  walls  acc/blank  "
          "cover  t_cover(s)  bumps  wall(s)")
    rows = []
    for name in args.arenas.split(","):
        arena = load_arena_spec(name)
        for seed in range(args.seeds):
            r = run_lidar_robot(arena, args.minutes * 60.0, seed, config)
            rows.append(r)
            print(f"{r.arena:7s} {seed:4d}  {r.mean_pose_error_m:8.3f} / {r.final_pose_error_m:6.3f}        "
                  f"{r.mean_dead_reckoning_error_m:8.3f} / {r.final_dead_reckoning_error_m:6.3f}         "
                  f"{r.mean_pose_error_m / max(r.mean_dead_reckoning_error_m, 1e-9):5.2f}  {r.mean_nees:5.1f}  "
                  f"{r.walls:5d}  {r.accuracy_score:4d}/{r.blank_map_score:<4d}  {r.coverage:5.2f}  "
                  f"{'-' if r.time_to_cover_s is None else f'{r.time_to_cover_s:.0f}':>10s}  {r.bumps:5d}  "
                  f"{r.wall_seconds:6.1f}",
                  flush=True)
    for name in dict.fromkeys(r.arena for r in rows):
        sel = [r for r in rows if r.arena == name]
        pe = np.mean([r.mean_pose_error_m for r in sel])
        de = np.mean([r.mean_dead_reckoning_error_m for r in sel])
        covered = sum(r.time_to_cover_s is not None for r in sel)
        print(f"{name}: mean pose error {pe:.3f} m, dead reckoning {de:.3f} m, ratio {pe / de:.2f}, "
              f"coverage {np.mean([r.coverage for r in sel]):.2f}, covered {covered}/{len(sel)}")
    return 0


def _team_table(args: argparse.Namespace, config: LidarRobotConfig) -> int:
    """Teams of LiDAR robots: did they cover every cluster, when, and how well each robot localised."""
    from world.arena_gen import load_arena_spec

    print("arena   seed  covered  t_cover(s)  coverage  accuracy/blank  pose err mean per robot (m)  "
          "dead reck. (m)  walls shared  wall(s)")
    summary = []
    for name in args.arenas.split(","):
        arena = load_arena_spec(name)
        for seed in range(args.seeds):
            started = time.perf_counter()
            m = LidarMission(arena, args.team, args.minutes, seed, config=config,
                             share_walls=not args.no_share).run()
            wall = time.perf_counter() - started
            t = m["time_to_cover_s"]
            pose = [r["mean_pose_error_m"] for r in m["per_robot"] if r["mean_pose_error_m"] is not None]
            dead = [r["dead_reckoning_error_m"] for r in m["per_robot"] if r["dead_reckoning_error_m"] is not None]
            summary.append((name, t is not None, t))
            print(f"{name:7s} {seed:4d}  {'yes' if t is not None else 'no':7s}  {'-' if t is None else f'{t:.0f}':>10s}"
                  f"  {m['coverage']:8.2f}  {m['accuracy_score']:6d}/{m['blank_map_score']:<6d}  "
                  f"{' '.join(f'{p:.3f}' for p in pose):27s}  {' '.join(f'{d:.3f}' for d in dead):14s}  "
                  f"{sum(r['teammate_walls'] for r in m['per_robot']):12d}  {wall:7.1f}", flush=True)
    for name in args.arenas.split(","):
        sel = [(c, t) for a, c, t in summary if a == name]
        times = [t for c, t in sel if c]
        print(f"{name}: covered {sum(c for c, _ in sel)}/{len(sel)}"
              + (f", time to cover mean {np.mean(times):.0f} s, max {max(times):.0f} s" if times else ""))
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    sys.exit(main())
