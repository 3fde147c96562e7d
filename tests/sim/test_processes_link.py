"""Each end of the world link against a hand-driven other end, in one process on real Zenoh sessions.

The world (`sim.world_proc.World`) meets a scripted robot, and the robot (`sim.robot_proc.RobotProcess`) a
scripted world, so the protocol's rules are checked message by message: joining, refusals, deployment, frames on
request, reports that are what gets scored, garbage that is counted and survived, the end of the mission.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from bridge import world_link as wl
from bridge.zenoh_conf import first_locator, open_session
from sim.mission import MissionConfig
from sim.phone_units import to_phone_pose
from sim.robot_proc import JoinError, RobotProcess
from sim.world_proc import World, WorldOptions
from world.arena import load_arena
from world.render import render
from world.score import score_map

GUARD_S = 20.0


@pytest.fixture
def sessions():
    """A world-side session and a robot-side session linked to it; both closed afterwards, no thread left."""
    before = set(threading.enumerate())
    with open_session() as world_side, open_session(listen=[], connect=first_locator(world_side)) as robot_side:
        yield world_side, robot_side
    assert world_side.is_closed() and robot_side.is_closed()
    deadline = time.monotonic() + 5
    while [t for t in threading.enumerate() if t not in before] and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [t for t in threading.enumerate() if t not in before] == []


def every(period_s: float, action):
    """A `while_waiting` hook that runs `action` at most once per period (and at once)."""
    last = [0.0]

    def hook() -> None:
        if time.monotonic() - last[0] >= period_s:
            last[0] = time.monotonic()
            action()

    return hook


class ScriptedEnd:
    """One side of the link driven by the test: publishes on `out_key`, files what arrives on `in_key`."""

    def __init__(self, session, in_key: str, out_key: str, token: str) -> None:
        self.inbox = wl.Inbox()
        self.got: list = []
        self._unread: list = []
        self._sub = session.declare_subscriber(in_key, self.inbox)
        self._pub = session.declare_publisher(out_key)
        self._token = session.liveliness().declare_token(token)
        self.session = session

    def send(self, msg: wl.Message, seq: int = 0) -> None:
        self._pub.put(wl.encode(msg, seq))

    def send_raw(self, data: bytes) -> None:
        self._pub.put(data)

    def poll(self) -> list:
        new = [msg for _name, _seq, msg in self.inbox.drain()]
        self.got += new
        self._unread += new
        return new

    def wait_for(self, kind: type, timeout: float = GUARD_S, while_waiting=None):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.poll()
            for i, msg in enumerate(self._unread):
                if isinstance(msg, kind):
                    del self._unread[:i + 1]
                    return msg
            if while_waiting is not None:
                while_waiting()
            time.sleep(0.002)
        raise AssertionError(f"no {kind.__name__} within {timeout} s; got {[type(m).__name__ for m in self.got]}")

    def close(self) -> None:
        for entity in (self._token, self._pub, self._sub):
            entity.undeclare()


def test_world_serves_a_scripted_robot_and_scores_its_reports(sessions):
    ws, rs = sessions
    realm = "linkw"
    arena = load_arena("arena1")
    cfg = MissionConfig(arena=arena, agents=1, minutes=0.05, seed=0, phone_mhz=104.0, particles=60,
                        policy="coordinated")
    world = World(cfg, ws, WorldOptions(realm=realm, final_wait_s=2.0))
    result: list = []
    runner = threading.Thread(target=lambda: result.append(world.run()))
    robot = ScriptedEnd(rs, wl.down_key(realm, "alpha"), wl.up_key(realm, "alpha"), wl.robot_token(realm, "alpha"))
    other = ScriptedEnd(rs, wl.down_key(realm, "beta"), wl.up_key(realm, "beta"), wl.robot_token(realm, "beta"))
    try:
        runner.start()
        # Until the world's subscription has reached this session a put goes nowhere: say HELLO until answered,
        # as `maslam robot` does.
        welcome = robot.wait_for(wl.Welcome, while_waiting=every(0.2, lambda: robot.send(wl.Hello("alpha"))))
        robot.send_raw(b"MW\x01\x05garbage")  # a JOINTS too short: counted, not fatal
        start = to_phone_pose(arena.start_pose())
        assert (welcome.index, welcome.rows, welcome.cols, welcome.cell_mm, welcome.start_pose, welcome.agents) == \
            (0, 16, 16, 250, start, 1)
        assert (welcome.phone_khz, welcome.particles, welcome.policy) == (104_000, 60, "coordinated")
        assert welcome.camera_height_m == pytest.approx(world.phone_camera.mount_height_m, abs=1e-6)
        assert welcome.camera_pitch_deg == pytest.approx(world.phone_camera.pitch_down_deg, abs=1e-5)
        assert welcome.camera_pitch_deg != 20.0, "the calibrated camera of `maslam run`, not the nominal one"
        refused = other.wait_for(wl.Refused, while_waiting=every(0.2, lambda: other.send(wl.Hello("beta"))))
        assert "full (1 robots)" in refused.reason
        other.send(wl.Hello("gamma"))  # the name on the key and in the HELLO must agree
        assert "HELLO names 'gamma' on the key of 'beta'" in other.wait_for(wl.Refused).reason
        assert robot.wait_for(wl.Deployed).t_us < 500_000  # the first robot enters at once
        grid = np.zeros((16, 16), np.uint8)
        grid[0, :] = 200  # the north wall, as a robot would have mapped it
        t = [0]

        def stand_and_report() -> None:
            t[0] += 8000
            robot.send(wl.Joints(t[0], tuple([512] * 18), start, start))

        robot.send(wl.FrameRequest(41))
        frame = robot.wait_for(wl.Frame, while_waiting=stand_and_report)
        assert frame.request_id == 41 and frame.image().shape == (144, 176, 3)
        robot.wait_for(wl.Accel, while_waiting=stand_and_report)
        robot.send(wl.Hello("alpha"))  # a repeated HELLO is answered again, not refused
        assert robot.wait_for(wl.Welcome, while_waiting=stand_and_report).index == 0
        robot.send(wl.Report(t[0], False, grid, (1000, 1000, 0), {"commands_sent": 3, "frames_offered": 9,
                                                                   "no_such_counter": 5}, {"vision": 777}))
        robot.send(wl.FrameRequest(100), seq=1)
        robot.send(wl.FrameRequest(101), seq=4)  # 2 and 3 never came
        robot.wait_for(wl.End, while_waiting=stand_and_report)
        robot.send(wl.Report(t[0], True, grid, (1000, 1000, 0), {"commands_sent": 4, "frames_offered": 10},
                             {"vision": 999}))
        robot.send(wl.Bye())
        runner.join(timeout=GUARD_S)
        assert not runner.is_alive()
    finally:
        world.stop.set()
        runner.join(timeout=GUARD_S)
        world.close()
        robot.close()
        other.close()
    metrics = result[0]
    assert world.inbox.counters.undecodable == 1
    assert world.by_name["alpha"].messages_lost == 2
    (alpha,) = metrics["per_robot"]
    assert alpha["name"] == "alpha" and alpha["deployed_at_s"] == 0.0
    assert alpha["commands"] == 4 and alpha["frames_offered"] == 10, "the final report is what gets scored"
    assert alpha["cycles"] == {"vision": 999}
    assert alpha["pose_error_m"] < 0.05, "a standing robot reporting the start pose is where it says"
    expected = score_map(grid, arena).accuracy_score
    assert alpha["accuracy_score"] == expected != metrics["blank_map_score"], "the reported map is what is judged"
    assert metrics["sim_seconds"] == 3.0 and len(metrics["coverage_curve"]) >= 2
    assert world.frames_rendered >= 1


def test_robot_joins_walks_asks_for_frames_and_reports_to_a_scripted_world(sessions):
    ws, rs = sessions
    realm = "linkr"
    arena = load_arena("arena1")
    world = ScriptedEnd(ws, wl.up_key(realm, "alpha"), wl.down_key(realm, "alpha"), wl.world_token(realm))
    stop = threading.Event()
    robot = RobotProcess(rs, "alpha", realm=realm, stop=stop, join_timeout_s=GUARD_S)
    outcome: list = []

    def life() -> None:
        robot.join()
        if robot.wait_deployed():
            robot.run()
        robot.finish()
        outcome.append("done")

    runner = threading.Thread(target=life)
    try:
        runner.start()
        assert world.wait_for(wl.Hello).name == "alpha"
        start = to_phone_pose(arena.start_pose())
        world.send(wl.Welcome(0, 5, 16, 16, 250, start, 1, phone_khz=120_000, particles=40, camera_height_m=0.3,
                              camera_pitch_deg=20.5))
        world.send(wl.Deployed(2_000_000))  # the robot takes up mission time from here
        x, y, th = arena.start_pose()
        frame = render(arena, (x, y, 0.32, th, np.deg2rad(20), 0.0), [], np.random.default_rng(2))
        answered = 0
        joints: list[wl.Joints] = []
        deadline = time.monotonic() + GUARD_S
        while time.monotonic() < deadline and not any(isinstance(m, wl.Report) for m in world.got):
            for msg in world.poll():
                if isinstance(msg, wl.FrameRequest):
                    world.send(wl.Frame.from_image(msg.request_id, 0, frame, wl.FrameEncoding.PNG))
                    answered += 1
                elif isinstance(msg, wl.Joints):
                    joints.append(msg)
            time.sleep(0.002)
        world.wait_for(wl.Report)  # consume everything up to the first report
        report = next(m for m in world.got if isinstance(m, wl.Report))
        assert robot.phone.cfg.mhz == 120.0 and robot.phone.cfg.particles == 40, "the phone the world asked for"
        cam = robot.phone.vision.calib
        assert cam.mount_height_m == pytest.approx(0.3) and cam.pitch_down_deg == pytest.approx(20.5)
        assert answered >= 1 and robot.frames_received >= 1
        assert report.grid.shape == (16, 16) and not report.final
        assert report.stats["frames_offered"] >= 1 and "commands_sent" in report.stats and report.cycles
        assert len(joints) > 20
        assert all(all(0 <= p <= 1023 for p in j.positions) for j in joints)
        steps = np.diff([j.t_us for j in joints])
        assert joints[0].t_us >= 2_000_000 and np.all(steps > 0) and np.median(steps) == 8000, "8 ms ticks"
        est = joints[0].estimate
        assert abs(est[0] - start[0]) < 30 and abs(est[1] - start[1]) < 30, "the phone starts at the shared origin"
        world.send(wl.End(3_000_000))
        final = world.wait_for(wl.Report)
        while final.final is False:
            final = world.wait_for(wl.Report)
        world.wait_for(wl.Bye)
        runner.join(timeout=GUARD_S)
        assert outcome == ["done"]
    finally:
        stop.set()
        runner.join(timeout=GUARD_S)
        robot.close()
        world.close()


def test_robot_refused_or_left_alone(sessions):
    ws, rs = sessions
    realm = "linkx"
    world = ScriptedEnd(ws, wl.up_key(realm, "beta"), wl.down_key(realm, "beta"), wl.world_token(realm))
    robot = RobotProcess(rs, "beta", realm=realm, join_timeout_s=GUARD_S)
    errors: list = []

    def join() -> None:
        try:
            robot.join()
        except JoinError as exc:
            errors.append(str(exc))

    runner = threading.Thread(target=join)
    try:
        runner.start()
        world.wait_for(wl.Hello)
        world.send(wl.Refused("the mission is over"))
        runner.join(timeout=GUARD_S)
        assert errors == ["the world refused beta: the mission is over"]
    finally:
        robot.close()
        world.close()
    lonely = RobotProcess(rs, "gamma", realm="nobody", join_timeout_s=0.3)
    try:
        with pytest.raises(JoinError, match="no world answered in realm 'nobody' within 0.3 s"):
            lonely.join()
    finally:
        lonely.close()


def test_robot_stops_when_the_world_goes_away(sessions):
    ws, rs = sessions
    realm = "linky"
    arena = load_arena("arena1")
    world = ScriptedEnd(ws, wl.up_key(realm, "delta"), wl.down_key(realm, "delta"), wl.world_token(realm))
    stop = threading.Event()
    robot = RobotProcess(rs, "delta", realm=realm, stop=stop, join_timeout_s=GUARD_S)
    runner = threading.Thread(target=lambda: (robot.join(), robot.wait_deployed() and robot.run()))
    try:
        runner.start()
        world.wait_for(wl.Hello)
        world.send(wl.Welcome(0, 1, 16, 16, 250, to_phone_pose(arena.start_pose()), 1, 235_000, 100))
        world.send(wl.Deployed(0))
        world.wait_for(wl.Joints)
        world.close()  # the world's liveliness token ends, as when its process dies
        runner.join(timeout=GUARD_S)
        assert not runner.is_alive() and robot.world_lost
        assert not robot.ended
    finally:
        stop.set()
        runner.join(timeout=GUARD_S)
        robot.close()
