"""Robots leave and join at any time and nobody waits (the paper's decentralised team), end to end."""

from tools.mission import Mission, MissionConfig
from world.arena import load_arena
from world.clock import US_PER_S


def test_a_robot_that_leaves_does_not_stop_the_other():
    mission = Mission(MissionConfig(arena=load_arena("arena3"), agents=2, minutes=1.5, seed=4, deploy_interval_s=2.0,
                                    leave={"Storm": 40.0}))
    rogue, storm = mission.robots
    commands_at_leave = []
    mission.clock.schedule_at(41 * US_PER_S, lambda: commands_at_leave.append(rogue.phone.stats.commands_sent))
    try:
        metrics = mission.run()
    finally:
        mission.close()
    assert storm.gone and storm.deployed_at_us is not None
    assert storm.phone.team.teammates or storm.phone.stats.team_messages_sent > 0, "Storm was part of the team"
    assert rogue.phone.stats.commands_sent > commands_at_leave[0] + 10, "Rogue carried on exploring"
    assert 1 not in rogue.phone.team.teammates, "Rogue noticed Storm was gone"
    assert metrics["per_robot"][0]["frames_processed"] > metrics["per_robot"][1]["frames_processed"]


def test_a_late_joiner_starts_from_the_others_landmarks():
    mission = Mission(MissionConfig(arena=load_arena("arena1"), agents=2, minutes=1.2, seed=2, deploy_interval_s=45.0))
    rogue, storm = mission.robots
    at_first_frame: list[int] = []
    original = storm.phone.map.observe

    def observe(pose, result):
        if not at_first_frame:
            at_first_frame.append(int((storm.phone.map.grid > 0).sum()))
        return original(pose, result)

    storm.phone.map.observe = observe
    try:
        mission.run()
    finally:
        mission.close()
    assert storm.deployed_at_us >= 45 * US_PER_S
    assert at_first_frame, "Storm processed frames after joining"
    assert at_first_frame[0] > 0, "landmarks from Rogue were in Storm's map before its own first frame"
    assert storm.phone.team.counters.landmarks_merged > 0


def test_the_first_robot_walks_out_of_the_start_cell_so_the_next_enters_soon():
    mission = Mission(MissionConfig(arena=load_arena("arena1"), agents=2, minutes=0.25, seed=0))
    rogue, storm = mission.robots
    sent = []
    send = rogue.phone._send_command
    rogue.phone._send_command = lambda cmd: (sent.append(cmd), send(cmd))
    try:
        mission.run()
    finally:
        mission.close()
    assert [c.reason for c in sent[:2]] == ["clear_start", "clear_start"]
    assert all(c.kind == "forward" for c in sent[:2])
    assert storm.deployed_at_us is not None and storm.deployed_at_us <= 12 * US_PER_S
