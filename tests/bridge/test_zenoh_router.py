"""`maslam router` as a real OS process: prints its locator, routes for clients, stops cleanly on SIGTERM."""

from __future__ import annotations

import signal
import time

import pytest

from bridge.l2cap import BluetoothDevice, Connected, SduReceived
from bridge.zenoh_conf import open_session
from helpers import maslam_process

GUARD_S = 20.0


@pytest.fixture
def router():
    proc = maslam_process("router", "--listen", "tcp/127.0.0.1:0")
    try:
        line = proc.stdout.readline().strip()
        assert line.startswith("tcp/127.0.0.1:"), (line, proc.stderr.read() if proc.poll() is not None else "")
        yield proc, line
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()


def test_router_links_two_clients_for_l2cap(router):
    proc, locator = router
    with open_session(listen=[], connect=locator, mode="client") as s1, \
            open_session(listen=[], connect=locator, mode="client") as s2:
        a = BluetoothDevice("alpha", "00:00:00:00:00:01", s1, realm="router")
        b = BluetoothDevice("beta", "00:00:00:00:00:02", s2, realm="router")
        try:
            b.listen(0x1001)
            deadline = time.monotonic() + GUARD_S
            while "00:00:00:00:00:02" not in a.peers and time.monotonic() < deadline:
                a.poll()
                time.sleep(0.001)
            ch = a.connect("00:00:00:00:00:02", 0x1001)
            got: list = []
            while not got and time.monotonic() < deadline:
                if any(isinstance(e, Connected) for e in a.poll()):
                    ch.send(b"through the router")
                got.extend(e.data for e in b.poll() if isinstance(e, SduReceived))
                time.sleep(0.001)
            assert got == [b"through the router"]
        finally:
            a.close()
            b.close()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0


def test_router_rejects_non_loopback_and_bad_endpoints():
    for bad in ("tcp/192.0.2.1:7447", "carrier-pigeon/x", "tcp/127.0.0.1:http"):
        proc = maslam_process("router", "--listen", bad)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 2, (bad, out, err)
        assert "endpoint" in err and bad.split("/")[0] in err
