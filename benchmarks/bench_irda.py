"""IrDA link: how fast the emulator frames and parses, and what goodput the emulated link gets against its wire rate.

The wire rate is what a real SIR line carries (baud / 10 bytes per second); goodput is application bytes delivered
to the controller per virtual second. An MCP2150 link is far below its wire rate because every 64-byte packet costs a
poll, a turnaround and an answer; these rows make that cost visible, and show how many virtual seconds the emulator
runs per wall second (what bounds a mission's speed).
"""

from __future__ import annotations

import time

from bridge.irda import sir
from bridge.irda.faults import WireFaults
from bridge.irda.link import IrdaPair

PAYLOAD = bytes(range(64))


def _wrap_rate(n: int = 20_000) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        sir.wrap(PAYLOAD, 12)
    return n / (time.perf_counter() - t0)


def _unwrap_rate(n: int = 5_000) -> float:
    wire = sir.wrap(PAYLOAD, 12) * n
    rx = sir.SirReceiver()
    t0 = time.perf_counter()
    frames = rx.feed(wire)
    elapsed = time.perf_counter() - t0
    assert len(frames) == n
    return n / elapsed


def _goodput(baud: int, paced: bool, ber: float = 0.0, total: int = 16_000, window: int = 1) -> dict:
    faults = WireFaults(seed=1, ber=ber) if ber else None
    pair = IrdaPair(seed=1, paced=paced, faults=faults,
                    chip_options={"ir_bauds": (baud,), "uart_baud": 115200, "window": window})
    try:
        t = 0
        while not (pair.phone.connected and pair.chip.connected):
            pair.pump(t)
            t += 1000
        pair.phone.send(bytes(total))
        got, start, w0 = 0, t, time.perf_counter()
        i_frames0 = pair.phone.counters.tx_i_frames
        while got < total:
            pair.pump(t)
            t += 1000
            got += len(pair.host.read())
        wall = time.perf_counter() - w0
        virtual_s = (t - start) / 1e6
        return {"goodput": total / virtual_s, "frames": (pair.phone.counters.tx_i_frames - i_frames0) / virtual_s,
                "speed": virtual_s / wall, "retx": pair.phone.counters.retransmissions}
    finally:
        pair.close()


def _idle_speed(virtual_us: int = 5_000_000) -> float:
    pair = IrdaPair(seed=2)
    try:
        t0 = time.perf_counter()
        for t in range(0, virtual_us, 1000):
            pair.pump(t)
        return virtual_us / 1e6 / (time.perf_counter() - t0)
    finally:
        pair.close()


def run() -> list[dict]:
    rows = []
    wire_frames_115k = 115200 / 10 / len(sir.wrap(PAYLOAD, 12))
    wrap = _wrap_rate()
    rows.append({"name": "SIR wrap, 64-byte payload (wall)", "value": wrap, "unit": "frames/s",
                 "reference": wire_frames_115k, "ratio": wrap / wire_frames_115k})
    unwrap = _unwrap_rate()
    rows.append({"name": "SIR receive state machine, 64-byte payload (wall)", "value": unwrap, "unit": "frames/s",
                 "reference": wire_frames_115k, "ratio": unwrap / wire_frames_115k})
    for baud, window in ((9600, 1), (115200, 1), (115200, 7)):
        r = _goodput(baud, paced=True, window=window)
        wire = baud / 10
        rows.append({"name": f"link goodput paced {baud} baud, window {window} (virtual)", "value": r["goodput"],
                     "unit": "B/s", "reference": wire, "ratio": r["goodput"] / wire})
        rows.append({"name": f"link I-frames paced {baud} baud, window {window} (virtual)", "value": r["frames"],
                     "unit": "frames/s", "reference": wire / (64 + 18), "ratio": r["frames"] / (wire / (64 + 18))})
    r = _goodput(115200, paced=True, ber=1e-3)
    rows.append({"name": "link goodput paced 115200 baud at BER 1e-3 (virtual)", "value": r["goodput"], "unit": "B/s",
                 "reference": 11520.0, "ratio": r["goodput"] / 11520.0})
    idle = _idle_speed()
    rows.append({"name": "emulator speed, idle link pumped every 1 ms", "value": idle, "unit": "virtual s/wall s",
                 "reference": 1.0, "ratio": idle})
    r = _goodput(115200, paced=False)
    rows.append({"name": "emulator speed, unpaced pty link moving data", "value": r["speed"],
                 "unit": "virtual s/wall s", "reference": 1.0, "ratio": r["speed"]})
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
