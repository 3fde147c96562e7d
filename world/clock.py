"""Virtual time for single-process runs.

Everything in a single-process run is driven by one scheduler, so a five-minute mission runs as fast as the host
allows and the same seed gives the same result. Time is an integer number of microseconds: floats would make
event order depend on rounding. Events at the same instant run in the order they were scheduled.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Callable

US_PER_S = 1_000_000
US_PER_MS = 1_000


class _Event:
    """A scheduled callback; the heap holds it as (time_us, seq, event), so the heap's comparisons are tuple
    comparisons in C (time, then the order scheduled: seq is unique, the event itself is never compared)."""

    __slots__ = ("time_us", "seq", "callback", "cancelled")

    def __init__(self, time_us: int, seq: int, callback: Callable[[], None]) -> None:
        self.time_us = time_us
        self.seq = seq
        self.callback = callback
        self.cancelled = False


class EventHandle:
    """Returned by `schedule`; `cancel()` stops the event from running."""

    def __init__(self, event: _Event) -> None:
        self._event = event

    @property
    def time_us(self) -> int:
        return self._event.time_us

    def cancel(self) -> None:
        self._event.cancelled = True


class VirtualClock:
    """An event scheduler with an integer microsecond clock."""

    def __init__(self, start_us: int = 0) -> None:
        self._now = int(start_us)
        self._queue: list[tuple[int, int, _Event]] = []
        self._seq = 0

    @property
    def now_us(self) -> int:
        return self._now

    @property
    def now_s(self) -> float:
        return self._now / US_PER_S

    def schedule_at(self, time_us: int, callback: Callable[[], None]) -> EventHandle:
        if time_us < self._now:
            raise ValueError(f"cannot schedule in the past: {time_us} us < now {self._now} us")
        return EventHandle(self._push(int(time_us), callback))

    def _push(self, time_us: int, callback: Callable[[], None]) -> _Event:
        event = _Event(time_us, self._seq, callback)
        heapq.heappush(self._queue, (time_us, self._seq, event))
        self._seq += 1
        return event

    def schedule_in(self, delay_us: int, callback: Callable[[], None]) -> EventHandle:
        if delay_us < 0:
            raise ValueError(f"negative delay {delay_us} us")
        return self.schedule_at(self._now + int(delay_us), callback)

    def every(self, period_us: int, callback: Callable[[], None], start_us: int | None = None) -> None:
        """Run `callback` periodically; it keeps running until the run ends."""
        if period_us <= 0:
            raise ValueError(f"period must be positive, got {period_us} us")
        period_us = int(period_us)
        queue, heappush = self._queue, heapq.heappush

        def tick() -> None:
            callback()
            # What schedule_in(period_us, tick) does, without its checks, and with the same event re-armed (no
            # handle to it exists, so nothing can cancel it or see it change): the same (time, seq) in the heap.
            seq = self._seq
            event.time_us = time_us = self._now + period_us
            event.seq = seq
            heappush(queue, (time_us, seq, event))
            self._seq = seq + 1

        event = self.schedule_at(self._now if start_us is None else start_us, tick)._event

    def next_time_us(self) -> int | None:
        queue = self._queue
        while queue and queue[0][2].cancelled:
            heapq.heappop(queue)
        return queue[0][0] if queue else None

    def run_before(self, end_us: int) -> None:
        """Run every event due before `end_us`, then set the clock to `end_us` (a lockstep window's end: what is
        due at `end_us` itself runs in the next window, after the window exchange)."""
        self._run(end_us, at_end=False)

    def run_until(self, end_us: int) -> None:
        """Run every event due at or before `end_us`, then set the clock to `end_us`."""
        self._run(end_us, at_end=True)

    def _run(self, end_us: int, at_end: bool) -> None:
        queue, pop = self._queue, heapq.heappop
        while queue:
            time_us, _, event = queue[0]
            if event.cancelled:
                pop(queue)
                continue
            if time_us > end_us or (time_us == end_us and not at_end):
                break
            pop(queue)
            self._now = time_us
            event.callback()
        self._now = max(self._now, int(end_us))


def run_paced(clock, end_us: int, stop, start_ns: int | None = None) -> int:
    """Drive a `VirtualClock` at wall-clock pace until `end_us` or `stop` (a threading.Event) is set.

    Both ends of the link keep their periodic work on a VirtualClock (the same schedule as `maslam run`), but here
    virtual time follows the wall clock: `clock.now_us` advances by the wall time elapsed since `start_ns`
    (time.monotonic_ns). A late process catches up by running the missed events back to back, so the schedule
    keeps its order even when the host is slow. Returns the worst lag seen (µs behind the wall clock).
    """
    start_us = clock.now_us
    start_ns = time.monotonic_ns() if start_ns is None else start_ns
    worst = 0
    while not stop.is_set():
        wall = start_us + (time.monotonic_ns() - start_ns) // 1000
        target = min(wall, end_us)
        if target > clock.now_us:
            nxt = clock.next_time_us()
            if nxt is not None:
                worst = max(worst, target - nxt)
            clock.run_until(target)
        if clock.now_us >= end_us:
            break
        nxt = clock.next_time_us()
        wake = end_us if nxt is None else min(nxt, end_us)
        wait_us = wake - (start_us + (time.monotonic_ns() - start_ns) // 1000)
        if wait_us > 0:
            stop.wait(min(wait_us, 50_000) / 1e6)
    return max(0, worst)
