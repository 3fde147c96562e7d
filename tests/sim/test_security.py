"""Issue 18's attacks against keyed missions: a hostile process on the same host, with real Zenoh sessions.

The attacker is what the issue measured on main: a second process that connects to a mission's loopback
endpoints, sniffs the radio (team messages over L2CAP) and injects. Here every injection must be dropped and counted
by the receiver, and the mission's metrics must equal an undisturbed run with the same seed (a different random key
per run: the key must not perturb determinism either).
"""

from __future__ import annotations

import json
import threading

import zenoh

from bridge import world_link as wl
from bridge.auth import TRAILER_BYTES, Authenticator, MissionKey
from bridge.l2cap import frames as f
from bridge.zenoh_conf import open_session
from phone_app.team import TeamMessage
from phone_app.team import encode as encode_team
from sim.mission import Mission, MissionConfig
from world.arena import load_arena
from world.clock import US_PER_S

MINUTES = 0.6
SEED = 3


def _config() -> MissionConfig:
    return MissionConfig(arena=load_arena("arena1"), agents=2, minutes=MINUTES, seed=SEED, deploy_interval_s=2.0)


def _drops(mission: Mission) -> dict[str, int]:
    total: dict[str, int] = {}
    for robot in mission.robots:
        for name, value in robot.radio.auth.counters.as_dict().items():
            total[name] = total.get(name, 0) + value
    return total


def _run(attack: bool) -> tuple[dict, dict[str, int], list[dict]]:
    mission = Mission(_config())
    injected: list[dict] = []
    try:
        if not attack:
            metrics = mission.run()
            return metrics, _drops(mission), injected
        endpoints = [mission.endpoint_for(i) for i in range(len(mission.robots))]
        captured: list[tuple[str, bytes]] = []
        lock = threading.Lock()

        def sniff(sample: zenoh.Sample) -> None:
            with lock:
                captured.append((str(sample.key_expr), sample.payload.to_bytes()))

        with open_session(listen=[], connect=endpoints) as attacker:
            sub = attacker.declare_subscriber("maslam/bt/**", sniff)
            rogue, storm = mission.robots

            def forged_team_message() -> bytes:
                # Robot 0's whole map as landmarks, as Rogue, to Storm: what turned Storm's map to 256 landmarks.
                rows, cols = mission.cfg.arena.rows, mission.cfg.arena.cols
                cells = tuple(range(rows * cols))
                msg = TeamMessage(0, 60000, rows, cols, (100, 100, 0), cells=cells, values=(255,) * len(cells))
                sdu = encode_team(msg)
                cid = next(ch.remote_cid for ch in rogue.radio.channels if ch.peer == storm.addr and ch.is_open)
                env = f.Envelope(f.KIND_RADIO, rogue.addr, storm.addr, 10**9, 0, f.basic_frame(cid, sdu))
                return env.encode()

            def inject() -> None:
                with lock:
                    radio = [(k, d) for k, d in captured if f.Envelope.decode(d[:-TRAILER_BYTES]).kind == f.KIND_RADIO
                             and len(d) > 60]
                assert radio, "the attacker heard team traffic to replay"
                key, sealed = radio[-1]
                plain = forged_team_message()
                storm_key = f"maslam/bt/{mission.realm}/rx/{storm.addr.replace(':', '')}"
                attempts = [
                    ("replayed", key, sealed),  # a real, sealed team frame, sent again
                    ("forged", key, sealed[:-TRAILER_BYTES - 1] + bytes([sealed[-TRAILER_BYTES - 1] ^ 1])
                     + sealed[-TRAILER_BYTES:]),  # one bit of the team message changed
                    ("wrong_key", storm_key, Authenticator(MissionKey.generate()).seal(
                        plain, f"maslam/bt/{mission.realm}".encode())),  # the forged map, under another key
                    ("unsigned", storm_key, b"MB"),  # shorter than a trailer
                    ("wrong_key", storm_key, plain),  # the forged map as main accepted it: no trailer at all
                ]
                for reason, k, data in attempts:
                    attacker.put(k, data)
                    injected.append({"reason": reason, "key": k})

            mission.clock.schedule_at(int(30 * US_PER_S), inject)
            metrics = mission.run()
            sub.undeclare()
        return metrics, _drops(mission), injected
    finally:
        mission.close()


def test_forged_replayed_and_wrongly_keyed_team_messages_are_dropped_and_the_metrics_do_not_change():
    quiet, quiet_drops, _ = _run(attack=False)
    attacked, drops, injected = _run(attack=True)
    assert quiet_drops["dropped"] == 0 and quiet_drops["accepted"] > 20, quiet_drops
    want = {"replayed": 0, "forged": 0, "wrong_key": 0, "unsigned": 0}
    for attempt in injected:
        want[attempt["reason"]] += 1
    assert len(injected) == 5
    assert {k: drops[k] for k in want} == want, drops
    for m in (quiet, attacked):
        m.pop("wall_seconds")
    assert json.dumps(attacked, sort_keys=True) == json.dumps(quiet, sort_keys=True)


def test_world_link_opens_only_sealed_messages_for_its_key():
    """Unit level (no processes): the codec round trip under a key, and each kind of bad sample."""
    key = MissionKey.generate()
    world, robot = Authenticator(key), Authenticator(key)
    down = wl.down_key("m", "Rogue")
    sealed = wl.seal(world, down, wl.encode(wl.End(5), 1))

    class Sample:
        def __init__(self, k: str, data: bytes) -> None:
            self.key_expr, self.payload = k, zenoh.ZBytes(data)

    inbox = wl.Inbox(robot)
    inbox(Sample(down, sealed))
    inbox(Sample(down, sealed))  # replayed
    inbox(Sample(wl.down_key("m", "Storm"), sealed))  # moved to another robot's key: the context differs
    inbox(Sample(down, wl.encode(wl.End(5), 2)))  # unsigned (no trailer: its last 28 bytes are not ours)
    inbox(Sample(down, wl.seal(Authenticator(MissionKey.generate()), down, wl.encode(wl.End(5), 3))))
    assert [type(m).__name__ for _, _, m in inbox.drain()] == ["End"]
    assert robot.counters.as_dict() == {"accepted": 1, "unsigned": 1, "wrong_key": 1, "forged": 1, "replayed": 1,
                                        "dropped": 4}
    assert inbox.counters.unauthenticated == 4
