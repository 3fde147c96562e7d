"""SIGINT and SIGTERM as a request to stop at the next tick, not as an exception from wherever Python happens to be.

Why: Python turns SIGINT into a KeyboardInterrupt raised in the middle of any call (a video frame half written, a
Zenoh session half closed) and SIGTERM kills the process outright, so on main an interrupted `maslam run` left no
metrics.json, a partial video and the Zenoh socket folder in /tmp. Here the first signal only sets an Event; the
mission loop checks it every 8 ms tick, stops, and the normal exit path scores what was done, finishes the video
and closes every session and folder. A second signal is the user insisting: it raises KeyboardInterrupt at once.
The exit status is the shell's convention, 128 + the signal number (130 SIGINT, 143 SIGTERM).
"""

from __future__ import annotations

import logging
import signal
import threading
from types import FrameType

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopOnSignals:
    """`with StopOnSignals() as stop:` — `stop` is a threading.Event set by the first SIGINT/SIGTERM; `signum`
    says which. Previous handlers are restored on exit. Only the main thread may install handlers (Python's rule);
    elsewhere this is an Event that no signal sets."""

    def __init__(self, event: threading.Event | None = None) -> None:
        self.event = event or threading.Event()
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt  # the second signal: stop now, whatever is half done
        self.signum = signum
        self.event.set()
        log.info("%s: stopping at the next tick", signal.Signals(signum).name)

    def __enter__(self) -> StopOnSignals:
        if threading.current_thread() is threading.main_thread():
            self._previous = {sig: signal.signal(sig, self._handle) for sig in SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    # the Event API, so a StopOnSignals can be passed where a stop Event is expected
    def is_set(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.event.wait(timeout)

    def set(self) -> None:
        self.event.set()

    @property
    def interrupted(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    @property
    def exit_code(self) -> int:
        """128 + the signal's number (130 for SIGINT, 143 for SIGTERM); 0 when no signal came."""
        return 128 + self.signum if self.signum is not None else 0


_WORKER: list[threading.Event | StopOnSignals] = []


def install_in_worker() -> None:
    """For a worker process whose main thread runs the missions: they stop at the next tick on SIGINT or
    SIGTERM and return their interrupted metrics."""
    stop = StopOnSignals().__enter__()
    _WORKER[:] = [stop]


def worker_stop() -> threading.Event | StopOnSignals:
    """This worker's stop request. In a Dask worker the missions run in a task thread, where no signal handler can
    be installed: the sweep sets it through `stop_worker` instead."""
    if not _WORKER:
        _WORKER.append(threading.Event())
    return _WORKER[0]


def stop_worker() -> None:
    """Run on every worker (`Client.run`) when a sweep is interrupted."""
    worker_stop().set()


def reset_worker() -> None:
    """Run on every worker before a sweep: a long-lived cluster's workers keep the module between sweeps."""
    _WORKER[:] = [threading.Event()]
