"""Team exploration closed loop on the built-in arenas, in an idealised grid world.

Team codec + explorer + planner + behaviour together, with everything else made perfect (pose known, motion
exact, vision = ray casting over the camera's field of view), so what is measured is the exploration strategy
itself: a team must cover every obstacle cluster, more robots must not be slower, and the team messages must
respect the MTU. The real world (body noise, blurred frames, particle filter) is the lead's integration.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from phone_app.behaviour import Behaviour, Command
from phone_app.explore import Explorer
from phone_app.team import TeamNode

arena_mod = pytest.importorskip("world.arena")

CELL = 250
STEP_MM = {"forward": 50, "back": -50, "crawl": 20}
SIDE_MM = 30
TURN_BAU = 2731
DURATION_US = {"forward": 500_000, "back": 500_000, "turn_left": 400_000, "turn_right": 400_000,
               "side_left": 500_000, "side_right": 500_000, "crawl": 1_000_000, "stand": 500_000,
               "getup_front": 3_000_000, "getup_back": 3_000_000}
FOV_HALF_BAU = 65536 * 26 // 360
RANGE_MM = 1500
_UNIT = [(math.cos(math.tau * i / 4096), math.sin(math.tau * i / 4096)) for i in range(4096)]


class ToyRobot:
    def __init__(self, rid: int, arena, start_us: int, policy: str) -> None:
        self.rid = rid
        self.arena = arena
        rows, cols = arena.rows, arena.cols
        self.grid = np.zeros((rows, cols), np.uint8)
        self.seen = np.zeros((rows, cols), bool)
        self.kind = np.zeros((rows, cols), np.uint8)  # WALL/GATE as the vision classifies them (by colour)
        r, c = arena.start
        self.pose = [c * CELL + CELL // 2, (rows - 1 - r) * CELL + CELL // 2, int(arena.heading_deg * 65536 // 360)]
        self.node = TeamNode(rid, rows, cols)
        self.explorer = Explorer(rows, cols, CELL, policy=policy)
        self.behaviour = Behaviour(rows, cols, CELL)
        self.busy_until = self.start_us = start_us
        self.bumped = False
        self.path_mm = 0
        self.plan = None
        self.crawl_log: list | None = None

    def cell(self, x: int, y: int):
        a = self.arena
        if not (0 <= x < a.cols * CELL and 0 <= y < a.rows * CELL):
            return None
        return a.rows - 1 - y // CELL, x // CELL

    def look(self) -> None:
        x0, y0, th = self.pose
        for off in range(-FOV_HALF_BAU, FOV_HALF_BAU + 1, 65536 * 4 // 360):
            ux, uy = _UNIT[((th + off) % 65536) >> 4]
            for d in range(50, RANGE_MM + 1, 50):
                cell = self.cell(int(x0 + ux * d), int(y0 + uy * d))
                if cell is None:
                    break
                if self.arena.grid[cell] != 0:
                    self.grid[cell] = 128 if self.grid[cell] == 0 else min(255, int(self.grid[cell]) + 1)
                    self.kind[cell] = self.arena.grid[cell]
                    break
                self.seen[cell] = True

    def execute(self, cmd: Command) -> None:
        x, y, th = self.pose
        if cmd.kind in ("turn_left", "turn_right"):
            th += (TURN_BAU if cmd.kind == "turn_left" else -TURN_BAU) * cmd.count
        elif cmd.kind in STEP_MM or cmd.kind in ("side_left", "side_right"):
            heading = th + (16384 if cmd.kind == "side_left" else -16384 if cmd.kind == "side_right" else 0)
            step = STEP_MM.get(cmd.kind, SIDE_MM)
            ux, uy = _UNIT[(heading % 65536) >> 4]
            for _ in range(cmd.count):
                nx, ny = int(x + ux * step), int(y + uy * step)
                cell = self.cell(nx, ny)
                kind = None if cell is None else int(self.arena.grid[cell])
                if kind is None or kind == 1 or (kind == 2 and cmd.kind != "crawl"):
                    self.bumped = True
                    break
                x, y = nx, ny
                self.path_mm += abs(step)
                if cmd.kind == "crawl" and self.crawl_log is not None:
                    self.crawl_log.append(cell)
        self.pose = [x, y, th % 65536]
        self.busy_until += DURATION_US[cmd.kind] * max(1, cmd.count)

    def decide(self, now_us: int) -> Command:
        gates = (self.grid > 0) & (self.kind == 2)  # own sightings and teammates' gate bits
        if self.bumped:
            self.explorer.report_bump(now_us, self.pose)
        others = list(self.node.teammates.values())
        self.plan = self.explorer.update(now_us, self.grid, self.seen, self.pose, others, gates=gates)
        cmd = self.behaviour.next_command(now_us, self.pose, self.plan.path, bumped=self.bumped,
                                          target_pose=self.plan.target_pose)
        self.bumped = False
        return cmd


GATED = """; the north half is reachable only by crawling under the gate
name: gated
heading: 90
........
..WW....
........
........
WWWGWWWW
........
........
.S......
"""


def run_team(arena_name: str, agents: int, policy: str = "paper", minutes: int = 5, interval_s: int = 10,
             arena=None, crawl_log: list | None = None):
    arena = arena or arena_mod.load_arena(arena_name)
    clusters = arena.clusters()
    robots = [ToyRobot(i + 1, arena, i * interval_s * 1_000_000, policy) for i in range(agents)]
    for r in robots:
        r.crawl_log = crawl_log
    end_us = minutes * 60 * 1_000_000
    max_sdu = 0
    while True:
        robot = min(robots, key=lambda r: (r.busy_until, r.rid))
        now = robot.busy_until
        if now >= end_us:
            return None, robots, max_sdu
        robot.look()
        team = np.maximum.reduce([r.grid for r in robots])
        if all(any(team[c] > 0 for c in cl) for cl in clusters):
            return now, robots, max_sdu
        sdu = robot.node.make_message(robot.grid, robot.pose, robot.plan.target_pose if robot.plan else None,
                                      now_us=now, kind=robot.kind)
        max_sdu = max(max_sdu, len(sdu))
        for other in robots:
            if other is not robot and now >= other.start_us:  # deployed robots listen
                other.node.receive(sdu, now, other.grid, other.kind)
        robot.execute(robot.decide(now))


@pytest.mark.parametrize("arena_name", ["arena1", "arena2", "arena3"])
def test_two_robots_cover_every_cluster_within_five_minutes(arena_name):
    t2, robots, max_sdu = run_team(arena_name, 2)
    assert t2 is not None, f"{arena_name}: two robots did not cover all clusters in 5 minutes"
    assert max_sdu <= 672
    assert all(r.node.counters.rejected == 0 for r in robots)
    assert all(r.node.counters.received > 0 for r in robots)


def test_robot_crawls_under_a_gate_to_reach_the_unknown_half():
    arena = arena_mod.parse_arena_text(GATED, "gated")
    crawls = []
    t, robots, _ = run_team("gated", 1, arena=arena, crawl_log=crawls)
    assert t is not None, "the cluster behind the gate was never seen"
    assert (4, 3) in crawls and all(arena.grid[cell] != 1 for cell in crawls)


def _total_time(agents: int, policy: str) -> int:
    times = [run_team(name, agents, policy)[0] for name in ("arena1", "arena2", "arena3")]
    return sum(300_000_000 if t is None else t for t in times)


def test_two_robots_beat_one_and_coordinated_four_beat_two():
    one = _total_time(1, "paper")
    two = _total_time(2, "paper")
    assert two <= one * 3 // 4, (one, two)
    # Under the paper's rule alone a third and fourth robot add little here (deployed 10 s apart, they arrive
    # when the first two have nearly finished), but they must not slow the team down much...
    assert _total_time(4, "paper") <= two * 105 // 100
    # ...while the coordinated policy (MinPos ranks, targets' neighbourhoods) makes four robots faster than two.
    assert _total_time(4, "coordinated") < _total_time(2, "coordinated")


def test_a_robot_that_leaves_does_not_stop_the_other():
    arena = arena_mod.load_arena("arena1")
    a, b = ToyRobot(1, arena, 0, "paper"), ToyRobot(2, arena, 10_000_000, "paper")
    now = 0
    while now < 300_000_000:
        robot = min((a, b) if now < 60_000_000 else (a,), key=lambda r: (r.busy_until, r.rid))
        now = robot.busy_until
        robot.look()
        sdu = robot.node.make_message(robot.grid, robot.pose, None, now_us=now)
        other = b if robot is a else a
        if now < 60_000_000:
            other.node.receive(sdu, now, other.grid)
        robot.execute(robot.decide(now))
    assert 2 not in a.node.teammates  # b went silent at 60 s and expired
    assert all(any(a.grid[c] > 0 for c in cl) for cl in arena.clusters())
