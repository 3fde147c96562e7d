"""A whole mission under IrDA bit errors and bursts and a lossy radio (issue 18): it runs to the end, the links
retransmit, and no message is delivered wrong — every byte a station hands up is the byte its peer was given."""

from __future__ import annotations

import json

from sim.assembly import LinkFaults
from sim.mission import Mission, MissionConfig
from world.arena import load_arena


def _record(obj, name: str, into: list[bytes]) -> None:
    original = getattr(obj, name)

    def wrapped(*args, **kwargs):
        out = original(*args, **kwargs)
        if name == "send":
            into.append(bytes(args[0]))
        else:
            into.append(bytes(out))
        return out

    setattr(obj, name, wrapped)


def _run(faults: LinkFaults | None, record: bool = False):
    cfg = MissionConfig(arena=load_arena("arena1"), agents=2, minutes=0.5, seed=5, deploy_interval_s=2.0,
                        faults=faults)
    mission = Mission(cfg)
    streams = []
    try:
        if record:
            for robot in mission.robots:
                phone, chip = robot.hw.ir_phone.station, robot.hw.ir_chip.station
                lanes = {k: [] for k in ("phone_sent", "chip_got", "chip_sent", "phone_got")}
                _record(phone, "send", lanes["phone_sent"])
                _record(chip, "recv", lanes["chip_got"])
                _record(chip, "send", lanes["chip_sent"])
                _record(phone, "recv", lanes["phone_got"])
                streams.append(lanes)
        metrics = mission.run()
    finally:
        mission.close()
    return metrics, streams


def test_a_mission_under_faults_finishes_with_nothing_delivered_wrong():
    faults = LinkFaults(irda_ber=1e-3, irda_burst_rate=1e-4, radio_loss=0.3)
    metrics, streams = _run(faults, record=True)
    assert metrics["sim_seconds"] == 30.0
    f = metrics["faults"]
    assert f["irda_bits_flipped"] > 0 and f["sir_crc_errors"] > 0, f
    assert f["irlap_retransmissions"] > 0, "the IrLAP stations resent what the faults destroyed"
    assert f["team_bad_crc"] == 0 and f["team_messages_received"] > 0, f
    for lanes in streams:
        for sent, got in (("phone_sent", "chip_got"), ("chip_sent", "phone_got")):
            a, b = b"".join(lanes[sent]), b"".join(lanes[got])
            assert len(b) > 100, (sent, len(a), len(b))
            assert a[:len(b)] == b, f"{got}: a byte delivered differs from what was sent"
    again, _ = _run(faults)
    metrics.pop("wall_seconds")
    again.pop("wall_seconds")
    assert json.dumps(metrics, sort_keys=True) == json.dumps(again, sort_keys=True), "seeded faults repeat"
