"""Team messages and exploration: message sizes against the L2CAP MTU, codec and decision speed.

Sizes are the product's promise (one SDU per message, compact at 64x64); speeds are host-side only (the phone
budget model is elsewhere) and are compared with the decision period they must fit in.
"""

from __future__ import annotations

import time

import numpy as np

from phone_app.explore import Explorer
from phone_app.team import DEFAULT_MTU, TeamNode, decode

_DECISION_PERIOD_US = 500_000  # one motion step: the explorer runs at most this often


def _random_map(rng: np.random.Generator, n: int, landmarks: int) -> np.ndarray:
    grid = np.zeros((n, n), np.uint8)
    idx = rng.choice(n * n, size=landmarks, replace=False)
    grid.reshape(-1)[idx] = rng.integers(100, 200, size=landmarks)
    return grid


def _sync(n: int, landmarks: int, mtu: int) -> tuple[int, int, int]:
    """(messages, total bytes, largest) for a new peer to receive a whole map."""
    rng = np.random.default_rng(n * 1000 + landmarks)
    a, b = TeamNode(1, n, n, mtu=mtu), TeamNode(2, n, n, mtu=mtu)
    ga = _random_map(rng, n, landmarks)
    gb = np.zeros_like(ga)
    sizes = []
    for t in range(100):
        data = a.make_message(ga, (1000, 1000, 0), (2000, 2000, 16384), now_us=t)
        sizes.append(len(data))
        b.receive(data, t, gb)
        a.receive(b.make_message(gb, (0, 0, 0), now_us=t), t, ga)
        if np.array_equal(ga, gb):
            break
    return len(sizes), sum(sizes), max(sizes)


def run() -> list[dict]:
    rows = []
    for n, landmarks in ((16, 40), (16, 256), (64, 600), (64, 1500)):
        count, total, largest = _sync(n, landmarks, DEFAULT_MTU)
        rows.append({"name": f"team sync {n}x{n}, {landmarks} landmarks: largest message", "value": largest,
                     "unit": "bytes", "reference": DEFAULT_MTU, "ratio": round(largest / DEFAULT_MTU, 3)})
        rows.append({"name": f"team sync {n}x{n}, {landmarks} landmarks: bytes per landmark ({count} msgs)",
                     "value": round(total / landmarks, 2), "unit": "B/landmark", "reference": 3,
                     "ratio": round(total / landmarks / 3, 3)})  # 3 = naive (u16 index, u8 value)

    rng = np.random.default_rng(1)
    node = TeamNode(1, 64, 64)
    grid = _random_map(rng, 64, 300)
    t0 = time.perf_counter()
    reps = 50
    for _ in range(reps):
        data = node.make_message(grid, (0, 0, 0), (0, 0, 0))
        decode(data)
    codec_us = (time.perf_counter() - t0) / reps * 1e6
    rows.append({"name": "team encode+decode 64x64 (host)", "value": round(codec_us, 1), "unit": "us",
                 "reference": _DECISION_PERIOD_US, "ratio": round(codec_us / _DECISION_PERIOD_US, 5)})

    for n in (16, 64):
        grid = np.where(rng.random((n, n)) < 0.1, 128, 0).astype(np.uint8)
        seen = np.zeros((n, n), bool)
        seen[:, : n // 2] = True
        ex = Explorer(n, n, 250)
        t0 = time.perf_counter()
        for i in range(10):
            ex.force_replan()
            ex.update(i, grid, seen, (1000, 1000, 0))
        us = (time.perf_counter() - t0) / 10 * 1e6
        rows.append({"name": f"explore decision {n}x{n} (host)", "value": round(us, 1), "unit": "us",
                     "reference": _DECISION_PERIOD_US, "ratio": round(us / _DECISION_PERIOD_US, 4)})
    return rows
