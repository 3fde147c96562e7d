"""Robots leave and join at any time and nobody waits (the paper's decentralised team), end to end."""

from sim.mission import Mission, MissionConfig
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


def test_a_crowded_team_shares_only_landmarks_seen_more_often():
    mission = Mission(MissionConfig(arena=load_arena("arena1"), agents=3, minutes=0.5, seed=1, deploy_interval_s=2.0))
    phones = [r.phone for r in mission.robots]
    seen = []  # (open channels, share threshold) after each team message of each robot

    def spy(phone):
        send = phone._send_team

        def send_and_note(now_us: int) -> None:
            send(now_us)
            if phone.mesh is not None and phone.mesh.open_channels:
                seen.append((len(phone.mesh.open_channels), phone.team.share_min_recency))
        phone._send_team = send_and_note

    for p in phones:
        spy(p)
    try:
        mission.run()
    finally:
        mission.close()
    cfg = phones[0].cfg
    assert cfg.crowded_teammates == 2 and cfg.share_min_recency_crowded > cfg.share_min_recency
    assert (2, cfg.share_min_recency_crowded) in seen, "all three robots met on the radio"
    assert (1, cfg.share_min_recency) in seen, "a pair is not a crowd"
    assert all(share == (cfg.share_min_recency_crowded if n >= 2 else cfg.share_min_recency) for n, share in seen)
