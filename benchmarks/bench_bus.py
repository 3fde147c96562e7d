"""Servo bus speed: the emulator beside a real 1 Mbps AX-12 bus.

Reference for each row = what the same traffic costs on a real bus: bytes × 10 µs (8N1 at 1 Mbps) plus the
Return Delay Time (default 250 → 500 µs) for answered instructions. ratio = measured rate / real-bus rate, so
> 1 means faster than the hardware. The pty rows go through `maslam controller --pty` in a subprocess and the
official dynamixel_sdk client, so they include the kernel pty, the client and the server loop.
"""

from __future__ import annotations

import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from bridge import dynamixel as dx
from firmware_emu import control_table as ct
from firmware_emu.bus import ServoBus

REPO = Path(__file__).resolve().parents[1]
BYTE_US = 10
RETURN_DELAY_US = 500


def real_bus_rate(bytes_out: int, bytes_in: int, answered: bool = True) -> float:
    """Transactions per second on a real 1 Mbps bus."""
    return 1e6 / ((bytes_out + bytes_in) * BYTE_US + (RETURN_DELAY_US if answered else 0))


def _row(name: str, value: float, unit: str, reference: float) -> dict:
    return {"name": name, "value": value, "unit": unit, "reference": reference, "ratio": value / reference}


def _timed(fn, seconds: float) -> float:  # noqa: ANN001 - a zero-argument callable
    n, start = 0, time.perf_counter()
    while True:
        for _ in range(50):
            fn()
        n += 50
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return n / elapsed


def in_process_rows(seconds: float = 0.5) -> list[dict]:
    bus = ServoBus.humanoid()
    read = dx.read(5, ct.PRESENT_POSITION, 2)
    sync = dx.sync_write(ct.GOAL_POSITION, 2, {i: dx.u16(500 + i) for i in range(1, 19)})
    rows = [
        _row("bus.feed READ 2 bytes (in process)", _timed(lambda: bus.feed(read), seconds), "packets/s",
             real_bus_rate(len(read), 8)),
        _row("bus.feed SYNC WRITE goal x18 (in process)", _timed(lambda: bus.feed(sync), seconds), "packets/s",
             real_bus_rate(len(sync), 0, answered=False)),
    ]
    bus.feed(dx.write(dx.BROADCAST_ID, ct.TORQUE_ENABLE, b"\x01"))
    flip = [0]

    def tick() -> None:
        flip[0] += 1
        if flip[0] % 100 == 0:
            bus.feed(dx.sync_write(ct.GOAL_POSITION, 2, {i: dx.u16(300 if flip[0] % 200 else 700)
                                                         for i in range(1, 19)}))
        bus.advance(8000)

    rows.append(_row("bus.advance 18 servos, 8 ms tick, moving", _timed(tick, seconds), "ticks/s", 125.0))
    rows.append(_row("controller tick: walk playback + SYNC WRITE + guard + servos", _controller_rate(seconds),
                     "ticks/s", 125.0))
    return rows


def _controller_rate(seconds: float) -> float:
    from bridge import phonelink as pl
    from bridge.stream import memory_pair
    from firmware_emu.bus import LocalBusPort
    from firmware_emu.controller import Controller
    from firmware_emu.motion.loader import load_motion_file
    from motions import default_motion_path

    motion_set, _ = load_motion_file(default_motion_path())
    servos = ServoBus.humanoid()
    phone, host = memory_pair()
    ctl = Controller(motion_set, LocalBusPort(servos), host)
    phone.write(pl.play(1, motion_set.commands["forward"], 0).encode())
    now = [0]

    def tick() -> None:
        now[0] += 8000
        servos.advance(8000)
        ctl.tick(now[0])
        phone.read()

    return _timed(tick, seconds)


def pty_rows(seconds: float = 1.0) -> list[dict]:
    from dynamixel_sdk import GroupSyncWrite, PacketHandler, PortHandler

    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "controller", "--pty"], cwd=REPO,
                            stdout=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 20)
        if not ready:
            raise RuntimeError("controller did not start")
        path = proc.stdout.readline().strip()
        port = PortHandler(path)
        port.openPort()
        port.setBaudRate(1_000_000)
        ph = PacketHandler(1.0)
        try:
            read_rate = _timed(lambda: ph.read2ByteTxRx(port, 5, ct.PRESENT_POSITION), seconds)
            group = GroupSyncWrite(port, ph, ct.GOAL_POSITION, 2)
            for i in range(1, 19):
                group.addParam(i, [0, 2])
            sync_len = 8 + 18 * 3
            ping_rate = _timed(lambda: ph.txRxPacket(port, [0xFF, 0xFF, 1, 2, dx.PING, 0]), seconds / 2)

            def sync_burst() -> None:  # 20 SYNC WRITEs then a READ, so the server has really handled them
                for _ in range(20):
                    group.txPacket()
                ph.read2ByteTxRx(port, 1, ct.GOAL_POSITION)

            start = time.perf_counter()
            bursts = 0
            while time.perf_counter() - start < seconds / 2:
                sync_burst()
                bursts += 1
            sync_rate = 20 * bursts / (time.perf_counter() - start)
        finally:
            port.closePort()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
        proc.stdout.close()
    return [
        _row("sdk read2ByteTxRx via pty", read_rate, "transactions/s", real_bus_rate(8, 8)),
        _row("sdk PING via pty", ping_rate, "transactions/s", real_bus_rate(6, 6)),
        _row("sdk GroupSyncWrite x18 via pty", sync_rate, "packets/s", real_bus_rate(sync_len, 0, answered=False)),
    ]


def run() -> list[dict]:
    return in_process_rows() + pty_rows()


if __name__ == "__main__":  # pragma: no cover
    for row in run():
        print(row)
