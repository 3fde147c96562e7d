"""L2CAP emulation: raw Zenoh (what the transport gives) against the shaped radio (what the phones get).

Raw Zenoh on loopback is ~100 us per round trip and ~200k messages/s, far faster than Bluetooth, so the radio's
timing must come from the shaper; these rows show both, and how fast the emulator runs a shaped link in virtual
time (emulated seconds per wall second is what bounds a mission's speed).
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from bridge.l2cap import BluetoothDevice, LinkModel, PeerFound, PeerLost, SduReceived
from bridge.zenoh_conf import first_locator, linked_sessions, open_session
from world.clock import VirtualClock

A, B = "00:00:00:00:00:0A", "00:00:00:00:00:0B"
PSM = 0x1001


def _raw_round_trip_us(a: zenoh.Session, b: zenoh.Session, n: int = 300, size: int = 100) -> float:
    """Ping-pong through two subscribers; the echo happens on the main thread (never Zenoh inside a callback)."""
    got = threading.Event()
    ping = threading.Event()
    sub_b = b.declare_subscriber("bench/ping", lambda s: ping.set())
    sub_a = a.declare_subscriber("bench/pong", lambda s: got.set())
    payload = bytes(size)
    block = zenoh.CongestionControl.BLOCK
    try:
        deadline = time.monotonic() + 5
        while not ping.is_set() and time.monotonic() < deadline:  # wait for the subscription to propagate
            a.put("bench/ping", payload, congestion_control=block)
            time.sleep(0.01)
        deadline = time.monotonic() + 5
        while not got.is_set() and time.monotonic() < deadline:
            b.put("bench/pong", payload, congestion_control=block)
            time.sleep(0.01)
        samples = []
        for _ in range(n):
            ping.clear()
            got.clear()
            t0 = time.perf_counter_ns()
            a.put("bench/ping", payload, congestion_control=block)
            ping.wait(2)
            b.put("bench/pong", payload, congestion_control=block)
            got.wait(2)
            samples.append((time.perf_counter_ns() - t0) / 1000)
        return statistics.median(samples)
    finally:
        sub_a.undeclare()
        sub_b.undeclare()


def _raw_rate(a: zenoh.Session, b: zenoh.Session, n: int = 20_000, size: int = 100) -> float:
    count = [0]
    done = threading.Event()

    def on(_s) -> None:
        count[0] += 1
        if count[0] >= n:
            done.set()

    sub = b.declare_subscriber("bench/rate", on)
    try:
        time.sleep(0.1)
        payload = bytes(size)
        t0 = time.perf_counter()
        for _ in range(n):
            a.put("bench/rate", payload, congestion_control=zenoh.CongestionControl.BLOCK)
        done.wait(10)
        return count[0] / (time.perf_counter() - t0)
    finally:
        sub.undeclare()


def _shaped(sessions, rate: str, sdu: int, n: int) -> tuple[float, float, float]:
    """-> (median one-way virtual latency us for lone SDUs, virtual throughput bit/s, emulated SDUs per wall s)."""
    clock = VirtualClock()
    model = LinkModel(rate=rate)
    a = BluetoothDevice("a", A, sessions[0], clock=clock, link_model=model, seed=1, realm=f"bench{rate}{sdu}")
    b = BluetoothDevice("b", B, sessions[1], clock=clock, link_model=model, seed=2, realm=f"bench{rate}{sdu}")
    try:
        b.listen(PSM, mtu=max(sdu, 48))
        ch = a.connect(B, PSM, mtu=max(sdu, 48))
        clock.run_until(3_000_000)
        b.poll()
        lat = []
        for i in range(50):
            t0 = clock.now_us
            ch.send(bytes([i]) * sdu)
            clock.run_until(t0 + 200_000)
            lat.extend(e.t_us - t0 for e in b.poll() if isinstance(e, SduReceived))
        start = clock.now_us
        wall0 = time.perf_counter()
        for _ in range(n):
            ch.send(b"x" * sdu)
        clock.run_until(start + 60_000_000)
        got = [e for e in b.poll() if isinstance(e, SduReceived)]
        wall = time.perf_counter() - wall0
        span = (got[-1].t_us - start) / 1e6
        return statistics.median(lat), len(got) * sdu * 8 / span, len(got) / wall
    finally:
        a.close()
        b.close()


def _wall_round_trip_ms(sessions, n: int = 30) -> float:
    """Two devices in wall time (as in a multi-process run), echoing: shaped latency plus polling granularity."""
    a = BluetoothDevice("a", A, sessions[0], seed=1, realm="benchwall")
    b = BluetoothDevice("b", B, sessions[1], seed=2, realm="benchwall")
    try:
        b.listen(PSM)
        deadline = time.monotonic() + 10
        while B not in a.peers and time.monotonic() < deadline:
            a.poll()
            time.sleep(0.0005)
        ch = a.connect(B, PSM)
        while not ch.is_open and time.monotonic() < deadline:
            a.poll()
            b.poll()
            time.sleep(0.0005)
        samples = []
        for i in range(n):
            t0 = time.perf_counter()
            ch.send(bytes([i]) * 100)
            echoed = False
            while not echoed and time.monotonic() < deadline + 10:
                for e in b.poll():
                    if isinstance(e, SduReceived):
                        e.channel.send(e.data)
                echoed = any(isinstance(e, SduReceived) for e in a.poll())
                time.sleep(0.0002)
            samples.append((time.perf_counter() - t0) * 1000)
        return statistics.median(samples)
    finally:
        a.close()
        b.close()


def _detection_ms(freeze: bool) -> float:
    """Time from killing (or freezing, with a 1 s lease) an echo peer process to PeerLost at this device."""
    repo = Path(__file__).resolve().parents[1]
    with open_session() as session:
        dev = BluetoothDevice("host", A, session, realm=f"benchdet{os.getpid()}")
        cmd = [sys.executable, "-m", "sim.echo_peer", "--connect", first_locator(session), "--addr", B,
               "--realm", dev.realm] + (["--lease-ms", "1000"] if freeze else [])
        proc = subprocess.Popen(cmd, cwd=repo, env=dict(os.environ, PYTHONPATH=str(repo)), stdin=subprocess.PIPE,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 20
            while not any(isinstance(e, PeerFound) for e in dev.poll()) and time.monotonic() < deadline:
                time.sleep(0.0005)
            proc.send_signal(signal.SIGSTOP if freeze else signal.SIGKILL)
            t0 = time.monotonic()
            while not any(isinstance(e, PeerLost) for e in dev.poll()) and time.monotonic() < deadline:
                time.sleep(0.0002)
            return (time.monotonic() - t0) * 1000
        finally:
            proc.kill()
            if freeze:
                proc.send_signal(signal.SIGCONT)
            proc.wait(10)
            proc.stdin.close()
            dev.close()


def run() -> list[dict]:
    rows = []
    with linked_sessions(2) as (s1, s2):
        rtt = _raw_round_trip_us(s1, s2)
        rows.append({"name": "zenoh raw round trip (100 B, median)", "value": rtt, "unit": "us",
                     "reference": 100.0, "ratio": rtt / 100.0})
        rate = _raw_rate(s1, s2)
        rows.append({"name": "zenoh raw one-way rate (100 B)", "value": rate, "unit": "msg/s",
                     "reference": 200_000.0, "ratio": rate / 200_000.0})
        for rate_name, sdu, ref_bps in (("basic", 668, 723.2e3), ("edr", 1017, 2.1e6), ("edr", 668, 2.1e6)):
            latency, bps, per_wall = _shaped((s1, s2), rate_name, sdu, 500)
            label = f"l2cap {rate_name} {sdu} B"
            # Reference: what the model promises for a lone SDU (host latency + air time + mean jitter).
            m = LinkModel(rate=rate_name)
            expected_ms = (m.host_latency_us + m.air_time_us(sdu + 4, 0.0, None) + m.jitter_us / 2) / 1000
            rows.append({"name": f"{label} one-way latency (virtual, median)", "value": latency / 1000, "unit": "ms",
                         "reference": expected_ms, "ratio": latency / 1000 / expected_ms})
            rows.append({"name": f"{label} throughput (virtual)", "value": bps / 1000, "unit": "kbit/s",
                         "reference": ref_bps / 1000, "ratio": bps / ref_bps})
            rows.append({"name": f"{label} emulator speed", "value": per_wall, "unit": "SDU/wall s",
                         "reference": bps / sdu / 8, "ratio": per_wall / (bps / sdu / 8)})
        wall_rtt = _wall_round_trip_ms((s1, s2))
        m = LinkModel()
        expected = 2 * (m.host_latency_us + m.air_time_us(104, 0.0, None) + m.jitter_us / 2) / 1000
        rows.append({"name": "l2cap edr 100 B round trip (wall time, median)", "value": wall_rtt, "unit": "ms",
                     "reference": expected, "ratio": wall_rtt / expected})
    killed = _detection_ms(freeze=False)
    rows.append({"name": "killed peer process -> PeerLost (wall)", "value": killed, "unit": "ms",
                 "reference": 20_000.0, "ratio": killed / 20_000.0})  # vs the radio's 20 s supervision timeout
    frozen = _detection_ms(freeze=True)
    rows.append({"name": "frozen peer (1 s lease) -> PeerLost (wall)", "value": frozen, "unit": "ms",
                 "reference": 1000.0, "ratio": frozen / 1000.0})
    return rows


if __name__ == "__main__":
    from benchmarks.__main__ import format_table

    print(format_table(run()))
