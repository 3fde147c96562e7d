"""L2CAP between OS processes through Zenoh, in wall time: a late joiner, an exchange, a killed peer detected.

The far end is `python -m sim.echo_peer` started with subprocess (never fork after zenoh.open).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from bridge.l2cap import BluetoothDevice, Connected, Disconnected, PeerFound, PeerLost, SduReceived
from bridge.l2cap import constants as c
from bridge.zenoh_conf import first_locator, open_session
from helpers import REPO
from world.clock import VirtualClock

HOST, ECHO = "00:00:00:00:00:01", "00:00:00:00:EC:01"
PSM = 0x1001
GUARD_S = 20.0  # a hang guard, not a timing assertion


def spawn_echo(locator: str, realm: str, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, "-m", "sim.echo_peer", "--connect", locator, "--addr", ECHO, "--psm", hex(PSM),
         "--realm", realm, "--mtu", "200", *extra],
        cwd=REPO, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def poll_until(dev: BluetoothDevice, want, seen: list, child: subprocess.Popen | None = None, tick=None) -> object:
    """Poll until an event matches; fail at once (with its stderr) if the child process died unexpectedly.
    `tick()` runs before each poll (advances a virtual clock)."""
    deadline = time.monotonic() + GUARD_S
    while time.monotonic() < deadline:
        if tick is not None:
            tick()
        for e in dev.poll():
            seen.append(e)
        hits = [e for e in seen if want(e)]
        if hits:
            return hits[0]
        if child is not None and child.poll() is not None:
            raise AssertionError(f"echo peer exited with {child.returncode}: {child.stderr.read()}")
        time.sleep(0.0005)
    raise AssertionError(f"not seen within the {GUARD_S} s guard; events so far: {seen}")


@pytest.fixture(params=["wall"])
def host(request):
    before = set(threading.enumerate())
    realm = "procs" + str(os.getpid())
    procs: list[subprocess.Popen] = []
    clock = VirtualClock() if request.param == "virtual" else None
    with open_session() as session:
        dev = BluetoothDevice("host", HOST, session, clock=clock, seed=3, realm=realm)

        def start(*extra: str) -> subprocess.Popen:
            p = spawn_echo(first_locator(session), realm, *extra)
            procs.append(p)
            return p

        try:
            yield dev, start
        finally:
            dev.close()
            for p in procs:
                if p.poll() is None:
                    p.kill()
                p.wait(timeout=10)
                p.stdin.close()
                p.stdout.close()
                p.stderr.close()
    assert session.is_closed()
    deadline = time.monotonic() + 5
    while [t for t in threading.enumerate() if t not in before] and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [t for t in threading.enumerate() if t not in before] == []


def test_late_joiner_in_another_process_exchanges_sdus(host):
    dev, start = host
    assert dev.poll() == []  # alone so far
    proc = start()
    seen: list = []
    found = poll_until(dev, lambda e: isinstance(e, PeerFound), seen, proc)
    assert (found.addr, found.name) == (ECHO, "echo")
    ch = dev.connect(ECHO, PSM, mtu=300)
    connected = poll_until(dev, lambda e: isinstance(e, Connected), seen, proc)
    assert connected.channel is ch and ch.outgoing_mtu == 200 and ch.incoming_mtu == 300
    sent = [bytes([i % 256]) * n for i, n in enumerate([0, 1, 48, 199, 200, 77, 5, 150, 3, 200])]
    t0 = time.monotonic()
    for sdu in sent:
        ch.send(sdu)
    echoes: list[SduReceived] = []
    deadline = time.monotonic() + GUARD_S
    while len(echoes) < len(sent) and time.monotonic() < deadline:
        echoes.extend(e for e in dev.poll() if isinstance(e, SduReceived))
        time.sleep(0.0005)
    assert [e.data for e in echoes] == sent  # boundaries and order survive two processes and the shaper
    round_trip_s = time.monotonic() - t0
    # Shaped both ways: at least two host latencies.
    assert round_trip_s >= 2 * dev.model.host_latency_us / 1e6
    assert proc.poll() is None


def test_killed_peer_detected_through_liveliness(host, record_property):
    dev, start = host
    proc = start()
    seen: list = []
    poll_until(dev, lambda e: isinstance(e, PeerFound), seen, proc)
    ch = dev.connect(ECHO, PSM)
    poll_until(dev, lambda e: isinstance(e, Connected), seen, proc)
    proc.kill()
    killed = time.monotonic()
    lost = poll_until(dev, lambda e: isinstance(e, PeerLost), seen)
    detection_s = time.monotonic() - killed
    record_property("killed_peer_detection_s", round(detection_s, 4))
    print(f"killed peer detected after {detection_s * 1000:.1f} ms")
    assert lost.addr == ECHO
    disc = [e for e in seen if isinstance(e, Disconnected)]
    assert [(d.channel, d.reason) for d in disc] == [(ch, c.KErrHCILinkDisconnection)]
    assert dev.peers == {}


def test_frozen_peer_detected_after_its_lease(host, record_property):
    """SIGSTOP: the sockets stay open, so only the lease (here 1 s, announced by the frozen side) reveals it."""
    dev, start = host
    proc = start("--lease-ms", "1000")
    seen: list = []
    poll_until(dev, lambda e: isinstance(e, PeerFound), seen, proc)
    proc.send_signal(signal.SIGSTOP)
    try:
        frozen = time.monotonic()
        poll_until(dev, lambda e: isinstance(e, PeerLost), seen)
        detection_s = time.monotonic() - frozen
    finally:
        proc.send_signal(signal.SIGCONT)
    record_property("frozen_peer_detection_s", round(detection_s, 3))
    print(f"frozen peer detected after {detection_s * 1000:.0f} ms")
    assert detection_s >= 0.5  # not before the lease ran (mostly) out: it was silence, not a closed socket


@pytest.mark.parametrize("host", ["virtual"], indirect=True)
def test_virtual_clocks_in_two_processes(host):
    """Each process on its own VirtualClock stepped along wall time (as a world process would step robots): frames
    from the other process are released when polled, at local virtual now + the sender's shaped delay."""
    dev, start = host
    clock = dev.timeline.clock
    t0 = time.monotonic_ns()

    def tick() -> None:
        clock.run_until((time.monotonic_ns() - t0) // 1000)

    proc = start("--virtual")
    seen: list = []
    poll_until(dev, lambda e: isinstance(e, PeerFound), seen, proc, tick)
    ch = dev.connect(ECHO, PSM)
    connected = poll_until(dev, lambda e: isinstance(e, Connected), seen, proc, tick)
    assert connected.t_us >= c.PAGING_MIN_US
    sent_at = clock.now_us
    ch.send(b"virtual ping")
    echo = poll_until(dev, lambda e: isinstance(e, SduReceived), seen, proc, tick)
    assert echo.data == b"virtual ping"
    assert echo.t_us - sent_at >= 2 * dev.model.host_latency_us  # shaped both ways, in virtual time
