"""MeshLinks: one channel per teammate, kept up across page timeouts and supervision drops (virtual time)."""

from __future__ import annotations

import pytest

from bridge.l2cap import BluetoothDevice, SduReceived
from bridge.l2cap.mesh import MeshLinks
from bridge.zenoh_conf import linked_sessions
from world.clock import VirtualClock

S = 1_000_000
ADDRS = ["00:00:00:00:00:01", "00:00:00:00:00:02", "00:00:00:00:00:03"]


@pytest.fixture
def mesh():
    clock = VirtualClock()
    where = {"far": set()}  # addresses currently out of everyone's range

    def distance(a: str, b: str) -> float:
        return 50.0 if a in where["far"] or b in where["far"] else 2.0

    with linked_sessions(3) as sessions:
        devs = [BluetoothDevice(f"r{i}", addr, sessions[i], clock=clock, distance_m=distance, seed=i)
                for i, addr in enumerate(ADDRS)]
        links = [MeshLinks(d) for d in devs]
        try:
            yield clock, links, where
        finally:
            for d in devs:
                d.close()


def step(clock, links, until_us, period_us=50_000):
    received = {link.device.addr: [] for link in links}
    while clock.now_us < until_us:
        clock.run_until(min(clock.now_us + period_us, until_us))
        for link in links:
            received[link.device.addr].extend(e.data for e in link.poll() if isinstance(e, SduReceived))
    return received


def test_full_mesh_one_channel_per_pair(mesh):
    clock, links, _ = mesh
    step(clock, links, 3 * S)
    for link in links:
        assert sorted(link.open_channels) == sorted(a for a in ADDRS if a != link.device.addr)
    assert links[0].broadcast(b"hello team") == 2
    got = step(clock, links, 4 * S)
    assert got[ADDRS[1]] == [b"hello team"] and got[ADDRS[2]] == [b"hello team"]


def test_late_arrival_in_range_is_connected_after_page_timeouts(mesh):
    clock, links, where = mesh
    where["far"] = {ADDRS[2]}
    step(clock, links, 12 * S)
    assert ADDRS[2] not in links[0].open_channels and links[0].retries >= 1
    where["far"] = set()
    step(clock, links, 20 * S)
    assert ADDRS[2] in links[0].open_channels and ADDRS[0] in links[2].open_channels


def test_link_dropped_out_of_range_comes_back(mesh):
    clock, links, where = mesh
    step(clock, links, 3 * S)
    where["far"] = {ADDRS[1]}
    step(clock, links, 25 * S)  # beyond the 20 s supervision timeout
    assert ADDRS[1] not in links[0].open_channels
    where["far"] = set()
    step(clock, links, 35 * S)
    assert ADDRS[1] in links[0].open_channels
    links[1].broadcast(b"back")
    got = step(clock, links, 36 * S)
    assert got[ADDRS[0]] == [b"back"] and got[ADDRS[2]] == [b"back"]
