"""The walking skeleton end to end: every link carries real bytes, and runs repeat exactly."""

import json
import threading
import time

import pytest
import zenoh

from bridge import dynamixel as dx
from bridge import zenoh_conf
from bridge.irda import sir
from sim.mission import Mission, MissionConfig
from world.arena import load_arena


def run_mission(**kw) -> tuple[Mission, dict]:
    cfg = MissionConfig(arena=load_arena(kw.pop("arena", "arena1")), **kw)
    mission = Mission(cfg)
    try:
        metrics = mission.run()
    finally:
        mission.close()
    return mission, metrics


@pytest.fixture(scope="module")
def traced_run():
    bus: dict[str, bytearray] = {}
    irda: dict[str, bytearray] = {}

    def bus_tap(robot, direction, data):
        bus.setdefault(f"{robot} {direction}", bytearray()).extend(data)

    def irda_tap(robot, direction, data):
        irda.setdefault(direction, bytearray()).extend(data)

    mission, metrics = run_mission(agents=2, minutes=0.5, seed=3, deploy_interval_s=2.0, bus_tap=bus_tap,
                                   irda_tap=irda_tap, links="pty")
    return mission, metrics, bus, irda


def test_bus_traffic_is_valid_protocol_1(traced_run):
    mission, metrics, bus, _ = traced_run
    to_servos = bus["Rogue host->bus"]
    parser = dx.PacketParser()
    packets = parser.feed(bytes(to_servos))
    assert len(packets) > 100, "the controller played motions: one SYNC WRITE per 8 ms tick"
    assert all(p.checksum_ok for p in packets)
    # every byte belongs to a packet: nothing dropped as garbage, nothing left over
    assert sum(len(p.encode()) for p in packets) == len(to_servos)
    syncs = [p for p in packets if p.code == dx.SYNC_WRITE]
    assert syncs and all(p.id == dx.BROADCAST_ID for p in syncs)
    goals = [p for p in syncs if p.params[0] == 30]  # Goal Position
    assert len(goals) > 100
    length = goals[0].params[1]
    assert set(goals[0].params[2::length + 1]) == set(range(1, 19)), "goal positions of all 18 servos"
    replies = dx.PacketParser().feed(bytes(bus["Rogue bus->host"]))
    assert replies and all(p.checksum_ok for p in replies), "load-guard polls were answered with status packets"


def test_phone_controller_link_carries_sir_frames_over_a_pty(traced_run):
    mission, _, _, irda = traced_run
    robot = mission.robots[0]
    assert robot.ir_wire_ends[0].path.startswith("/dev/pts/"), "a real pty"
    for direction in ("Rogue.phone->Rogue.mcp2150", "Rogue.mcp2150->Rogue.phone"):
        wire = bytes(irda[direction])
        rx = sir.SirReceiver(max_frame=2048)
        frames = rx.feed(wire)
        assert len(frames) > 20
        assert rx.counters.rx_crc_errors == 0 and rx.counters.rx_frames == len(frames)
        # a frame's FCS checks: recompute it for one frame by wrapping its payload again
        assert sir.wrap(frames[0], xbofs=0)[1:] in wire or sir.wrap(frames[0])[-3:] in wire
    assert robot.controller.counters.messages > 0


def test_team_messages_go_through_zenoh():
    seen: list[bytes] = []
    lock = threading.Lock()
    cfg = MissionConfig(arena=load_arena("arena1"), agents=2, minutes=0.6, seed=1, deploy_interval_s=1.0)
    mission = Mission(cfg)
    try:
        # a third, independent session linked to the robots' Zenoh network sees their L2CAP traffic
        with zenoh_conf.open_session(listen=[], connect=[mission.endpoint_for(0)]) as spy:
            def on_sample(sample: zenoh.Sample) -> None:
                with lock:
                    seen.append(bytes(sample.payload.to_bytes()))

            sub = spy.declare_subscriber("maslam/bt/**", on_sample)
            zenoh_conf.wait_linked([spy, mission.robots[0].session])
            for i, robot in enumerate(mission.robots):  # until every robot's session routes to the spy
                probe = f"maslam/bt/probe/{i}".encode()
                deadline = time.monotonic() + 5
                while probe not in seen and time.monotonic() < deadline:
                    robot.session.put(probe.decode(), probe)
                    time.sleep(0.02)
                assert probe in seen
            with lock:
                seen.clear()
            metrics = mission.run()
            sub.undeclare()
    finally:
        mission.close()
    sent = sum(r["team_bytes_sent"] for r in metrics["per_robot"])
    assert sent > 0
    assert all(r.radio.counters.sdus_received > 0 for r in mission.robots)
    with lock:
        assert len(seen) > 0 and sum(len(s) for s in seen) >= sent


def test_the_irda_wire_on_a_pty_or_in_memory_gives_the_same_run(traced_run):
    """The in-process pipe carries the same SIR bytes as the pty (which delivers deterministically by draining
    exactly what its peer wrote), so only the transport differs: byte for byte the same wire, the same metrics."""
    mission_pty, on_pty, _, irda_pty = traced_run
    irda_mem: dict[str, bytearray] = {}

    def irda_tap(robot, direction, data):
        irda_mem.setdefault(direction, bytearray()).extend(data)

    mission_mem, in_memory = run_mission(agents=2, minutes=0.5, seed=3, deploy_interval_s=2.0, irda_tap=irda_tap,
                                         links="memory")
    assert not hasattr(mission_mem.robots[0].ir_wire_ends[0], "path"), "no pty was opened"
    assert irda_mem == irda_pty
    on_pty, in_memory = ({k: v for k, v in m.items() if k != "wall_seconds"} for m in (on_pty, in_memory))
    assert json.dumps(on_pty, sort_keys=True) == json.dumps(in_memory, sort_keys=True)


def test_same_seed_same_metrics():
    _, a = run_mission(agents=2, minutes=0.5, seed=11, deploy_interval_s=2.0)
    _, b = run_mission(agents=2, minutes=0.5, seed=11, deploy_interval_s=2.0)
    a.pop("wall_seconds")
    b.pop("wall_seconds")
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    _, c = run_mission(agents=2, minutes=0.5, seed=12, deploy_interval_s=2.0)
    c.pop("wall_seconds")
    assert json.dumps(a, sort_keys=True) != json.dumps(c, sort_keys=True)


def test_metrics_keys(traced_run):
    _, m, _, _ = traced_run
    for key in ("arena", "agents", "seed", "sim_seconds", "wall_seconds", "accuracy_score", "accuracy_max",
                "blank_map_score", "coverage", "clusters_found", "clusters_total", "time_to_cover_s", "per_robot"):
        assert key in m
    assert m["accuracy_max"] == 256 and m["clusters_total"] == 6 and m["blank_map_score"] == 228
    for rb in m["per_robot"]:
        for key in ("name", "accuracy_score", "coverage", "pose_error_m", "mean_pose_error_m"):
            assert key in rb
    assert [rb["name"] for rb in m["per_robot"]] == ["Rogue", "Storm"]
