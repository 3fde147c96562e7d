"""The two kinds of time a device can run on.

In a single-process run every device shares the run's `VirtualClock`: timers are clock events, so the order of
everything is fixed by the seed. In a multi-process run each process has its own wall clock and timers fire when
the application calls `poll()` (the device owns no thread, so there is nothing to leak or to race with).
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable
from typing import Protocol


class Timer(Protocol):
    def cancel(self) -> None: ...


class Timeline(Protocol):
    virtual: bool

    def now_us(self) -> int: ...

    def call_at(self, time_us: int, callback: Callable[[], None]) -> Timer: ...

    def run_due(self) -> None: ...


class VirtualTimeline:
    """Timers on the shared VirtualClock; `run_due` does nothing because the run loop drives the clock."""

    virtual = True

    def __init__(self, clock) -> None:  # world.clock.VirtualClock (duck-typed: schedule_at, now_us)
        self.clock = clock

    def now_us(self) -> int:
        return int(self.clock.now_us)

    def call_at(self, time_us: int, callback: Callable[[], None]) -> Timer:
        return self.clock.schedule_at(max(int(time_us), self.now_us()), callback)

    def run_due(self) -> None:
        return None


class _WallTimer:
    __slots__ = ("cancelled",)

    def __init__(self) -> None:
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True


class WallTimeline:
    """Monotonic microseconds since creation; timers run from `run_due` (called by `poll`)."""

    virtual = False

    def __init__(self) -> None:
        self._t0 = time.monotonic_ns()
        self._heap: list[tuple[int, int, _WallTimer, Callable[[], None]]] = []
        self._seq = itertools.count()

    def now_us(self) -> int:
        return (time.monotonic_ns() - self._t0) // 1000

    def from_monotonic_ns(self, t_ns: int) -> int:
        return (t_ns - self._t0) // 1000

    def call_at(self, time_us: int, callback: Callable[[], None]) -> Timer:
        timer = _WallTimer()
        heapq.heappush(self._heap, (int(time_us), next(self._seq), timer, callback))
        return timer

    def run_due(self) -> None:
        now = self.now_us()
        while self._heap and self._heap[0][0] <= now:
            _t, _s, timer, callback = heapq.heappop(self._heap)
            if not timer.cancelled:
                callback()
