"""The controller's motion player: pages in, one set of goal positions per motion tick out.

Behaviour follows the CM-5-class playback described in docs/motion-format.md (after ROBOTIS's DARwIn `Action`
module, reimplemented from the description, not the code): each step moves every joint from its previous target
to the key frame in the step's scheduled ticks with a trapezoidal speed profile; a joint whose direction continues
into the next key frame (and no pause follows, and playback goes on) passes the key frame at cruise speed instead
of stopping; after a page pass comes repeat, `next`, or, once a stop is requested, `exit`.

Work per step is done once, at the step's start, with numpy (a table of T rows); `tick()` only hands out the next
row, because it runs every 8 ms for every robot of every run.
"""

from __future__ import annotations

import logging
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from bridge.errors import MaslamError, ProtocolError
from bridge.phonelink import MotionResult

from .model import MotionPage, MotionSet

log = logging.getLogger(__name__)

DEFAULT_TICK_US = 8000
# Planned steps kept per robot: a walking robot meets a few hundred distinct (step, state) pairs in half an
# hour; the least recently used go first, so a long mission's cache stays under 400 KiB (1.4 KiB a plan). Engines
# sharing their plans (`SharedPlans`) keep this many per engine, together.
_PLAN_CACHE_SIZE = 256


class UnknownPageError(ProtocolError):
    """PLAY of a page that is empty or not in the motion set."""


class PlaybackBusyError(MaslamError, RuntimeError):
    """PLAY while a motion is playing (the controller must STOP/HALT first, as the real board does)."""


@dataclass(frozen=True)
class PlaybackEvent:
    """`page_end`: one pass of `page` finished. `done`: playback of the chain started at `page` ended.

    `steps` is the number of looping-page completions so far (the walking steps taken); `result` is set on `done`.
    """

    kind: str
    page: int
    result: MotionResult | None
    steps: int


def trapezoid_offsets(disp: np.ndarray, v_in: np.ndarray, zero_finish: np.ndarray, ticks: int,
                      accel: int) -> tuple[np.ndarray, np.ndarray]:
    """Displacement from the step's start after each tick 1..ticks, per joint, and each joint's end velocity.

    Speed ramps linearly from `v_in` to a cruise speed over `a` ticks, cruises, then ramps to 0 over `a` ticks
    (zero finish) or stays at cruise (the joint continues into the next key frame). `a` = accel, shrunk to
    ticks // 2 when the step is too short for two ramps. The cruise speed is whatever makes the displacement
    after `ticks` ticks exactly `disp`. If an incoming speed is so high that ramping down from it would overshoot
    the key frame, that joint takes its new speed at once (no ramp-in) so its motion stays monotone.
    """
    t_total = float(ticks)
    a = float(min(accel, ticks // 2))
    a_in = np.full(disp.shape, a)

    def cruise(a_in: np.ndarray) -> np.ndarray:
        denom = np.where(zero_finish, t_total - a_in / 2 - a / 2, t_total - a_in / 2)
        return (disp - a_in * v_in / 2) / denom

    v_c = cruise(a_in)
    overshoot = v_c * disp < 0
    if overshoot.any():
        a_in = np.where(overshoot, 0.0, a_in)
        v_c = cruise(a_in)
    v_out = np.where(zero_finish, 0.0, v_c)
    t = np.arange(1, ticks + 1, dtype=float)[:, None]
    x1 = a_in * (v_in + v_c) / 2
    x2 = x1 + v_c * (t_total - a - a_in)
    ramp_in = v_in * t + (v_c - v_in) * t * t / (2 * np.maximum(a_in, 1.0))
    u = t - (t_total - a)
    ramp_out = x2 + v_c * u + (v_out - v_c) * u * u / (2 * max(a, 1.0))
    x = np.where(t <= a_in, ramp_in, np.where(t > t_total - a, ramp_out, x1 + v_c * (t - a_in)))
    return x, v_out


class _CompiledPage:
    """A page as arrays in joint order: key frames (NaN = joint not driven) and the speed-rated schedule."""

    __slots__ = ("page", "targets", "schedule", "slopes")

    def __init__(self, page: MotionPage, joint_index: dict[int, int]) -> None:
        self.page = page
        self.targets = np.full((len(page.steps), len(joint_index)), np.nan)
        for row, step in enumerate(page.steps):
            for joint, position in step.positions.items():
                self.targets[row, joint_index[joint]] = position
        self.schedule = page.schedule()
        self.slopes = page.slopes


class _Shelf:
    """The compiled pages, planned steps and step-to-step hops of one motion set with one set of offsets, and the
    engines using them (their count sets how many plans are kept)."""

    __slots__ = ("motion_set", "compiled", "plans", "hops", "engines")

    def __init__(self, motion_set: MotionSet) -> None:
        self.motion_set = motion_set  # held, so that the id in the shelf's key stays this set's
        self.compiled: dict[int, _CompiledPage] = {}
        self.plans: dict[tuple, tuple[np.ndarray, np.ndarray, int]] = {}
        self.hops: dict[tuple, tuple[tuple, np.ndarray]] = {}
        self.engines: weakref.WeakSet = weakref.WeakSet()

    def kept(self) -> int:
        return _PLAN_CACHE_SIZE * max(1, len(self.engines))


class SharedPlans:
    """Planned steps shared by the engines given it (the robots of one mission): a team walks the same gait pages
    from the same states, so a step one robot planned is the step the next would plan (of a 2-robot minute's 211
    plans, 87 were another robot's; of a 4-robot minute's 384, 246), and a plan is about 0.2 ms of numpy.

    A plan is a pure function of its key and of the engine's compiled pages, offsets and position range, so engines
    share a shelf only when they play the same motion set object with the same offsets; any other engine gets a
    shelf of its own. The motion set must not be edited while engines play it (an engine compiles a page once).
    One per mission, not per process: a second mission plans its steps afresh, as a separate run would."""

    def __init__(self) -> None:
        self._shelves: dict[tuple[int, bytes], _Shelf] = {}

    def shelf(self, motion_set: MotionSet, offsets: np.ndarray) -> _Shelf:
        key = (id(motion_set), offsets.tobytes())
        shelf = self._shelves.get(key)
        if shelf is None or shelf.motion_set is not motion_set:
            shelf = self._shelves[key] = _Shelf(motion_set)
        return shelf


class PlaybackEngine:
    """Plays one chain of pages at a time; the owner calls `tick()` once per motion tick (`tick_us`).

    `offsets` (joint ID → position units) are added just before output, then values are clamped to
    0..position_max. Call `sync_positions()` with the servos' present positions before the first play so the
    first step starts from where the robot is; otherwise the first step starts at its own key frame (undriven
    joints at centre).
    """

    def __init__(self, motion_set: MotionSet, tick_us: int = DEFAULT_TICK_US,
                 offsets: Mapping[int, int] | None = None, shared: SharedPlans | None = None) -> None:
        if tick_us <= 0:
            raise ValueError(f"tick_us must be positive, got {tick_us}")
        self.motion_set = motion_set
        self.tick_us = tick_us
        self._ids = list(motion_set.joints)
        self._index = {joint: i for i, joint in enumerate(self._ids)}
        offsets = dict(offsets or {})
        unknown = set(offsets) - set(self._ids)
        if unknown:
            raise ValueError(f"offsets for joints {sorted(unknown)} that the motion set does not drive")
        self._offsets = np.array([offsets.get(joint, 0) for joint in self._ids], dtype=float)
        self._pmax = motion_set.position_max
        # Compiled pages, plans and hops: the engine's own, or a shelf shared with the other engines given `shared`.
        shelf = (shared if shared is not None else SharedPlans()).shelf(motion_set, self._offsets)
        shelf.engines.add(self)
        self._shelf = shelf
        self._compiled = shelf.compiled
        self.looping_pages = frozenset(self._find_looping_pages())
        self._target: np.ndarray | None = None  # last key frame (without offsets)
        self._velocity = np.zeros(len(self._ids))
        self._events: list[PlaybackEvent] = []
        self._slopes_pending: dict[int, int] | None = None
        self._last_slopes: dict[int, int] | None = None
        self._active = False
        self._page: _CompiledPage | None = None
        self._rows: np.ndarray | list = []  # goal rows of the current step, one per tick (uint16)
        self._row_i = 0
        self._pause_left = 0
        self._step_start: np.ndarray | None = None
        self._plans = shelf.plans
        # The plan key the present target and velocity came from (None: set some other way), and, by (that key,
        # page, step, next page), the key and target of the step that follows it: `_begin_step` without the arrays.
        self._state: tuple | None = None
        self._hops = shelf.hops

    # ---- public interface -------------------------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        return self._active

    @property
    def current_page(self) -> int | None:
        return self._page.page.number if self._active and self._page else None

    @property
    def slopes(self) -> dict[int, int]:
        """Compliance slopes of the page playing now (empty when idle)."""
        return dict(self._page.slopes) if self._active and self._page else {}

    def pop_slopes(self) -> dict[int, int] | None:
        """Slopes to write because a page with different compliance started since the last call, else None."""
        pending, self._slopes_pending = self._slopes_pending, None
        return pending

    def sync_positions(self, positions: Mapping[int, int] | Sequence[int]) -> None:
        """Tell the engine where the joints are (present positions, offsets included), e.g. at boot."""
        if self._active:
            raise PlaybackBusyError("cannot resynchronise positions while playing")
        target = np.full(len(self._ids), (self._pmax + 1) / 2)
        for i, joint in enumerate(self._ids):
            if isinstance(positions, Mapping):
                if joint in positions:
                    target[i] = positions[joint] - self._offsets[i]
            elif joint < len(positions):
                target[i] = positions[joint] - self._offsets[i]
        self._target = target
        self._velocity = np.zeros(len(self._ids))
        self._state = None

    def play(self, page: int, count: int = 0) -> None:
        """Start the chain at `page`; a looping chain stops (→ exit) after `count` looping-page passes (0 = never)."""
        if self._active:
            raise PlaybackBusyError(f"page {self.current_page} is playing")
        if not isinstance(count, int) or count < 0:
            raise ValueError(f"count must be a non-negative integer, got {count!r}")
        if page not in self.motion_set.pages:
            raise UnknownPageError(f"page {page} is empty or not in motion set {self.motion_set.name!r}")
        self._start_page = page
        self._count = count
        self._completions = 0
        self._stop_requested = False
        self._stopping = False
        self._stop_visited: set[int] = set()
        self._active = True
        self._last_slopes = None
        if self._target is None:
            first = self._compile(page).targets[0]
            self._target = np.where(np.isnan(first), (self._pmax + 1) / 2, first)
            self._state = None
        self._enter_page(page)
        self._begin_step()

    def stop(self) -> None:
        """Finish the current page pass, then go to its exit page (0 = end); following pages also take their exit."""
        if self._active:
            self._stop_requested = True

    def halt(self) -> None:
        """End playback now, holding the last sent positions (load guard, HALT)."""
        if not self._active:
            return
        if self._row_i > 0:
            self._target = np.array(self._rows[self._row_i - 1], dtype=float) - self._offsets
        elif self._step_start is not None:
            self._target = self._step_start
        self._velocity = np.zeros(len(self._ids))
        self._state = None
        self._finish(MotionResult.HALTED)

    @property
    def joint_ids(self) -> list[int]:
        """The joints in the order of a goal row (`tick_row`)."""
        return self._ids

    def tick(self) -> dict[int, int] | None:
        """Goal positions (joint ID → position) for this tick, or None when idle."""
        row = self.tick_row()
        return None if row is None else dict(zip(self._ids, row.tolist(), strict=True))

    def tick_row(self) -> np.ndarray | None:
        """`tick` as the planned row itself: goal positions in `joint_ids` order (a read-only uint16 array from the
        step's cached plan), or None when idle. The controller keys its built SYNC WRITE packets on the row's
        bytes, so a replayed step costs no dictionary and no packet build."""
        if not self._active:
            return None
        rows = self._rows
        if self._row_i < len(rows):
            row = rows[self._row_i]
            self._row_i += 1
            if self._row_i == len(rows) and self._pause_left == 0:
                self._step_done()
            return row
        self._pause_left -= 1
        row = rows[-1]  # the pause holds the step's last row
        if self._pause_left == 0:
            self._step_done()
        return row

    def pop_events(self) -> list[PlaybackEvent]:
        events, self._events = self._events, []
        return events

    # ---- chaining ---------------------------------------------------------------------------------------------

    def _find_looping_pages(self) -> set[int]:
        pages = self.motion_set.pages
        looping = set()
        for number in pages:
            seen = set()
            nxt = pages[number].next
            while nxt in pages and nxt not in seen:
                if nxt == number:
                    looping.add(number)
                    break
                seen.add(nxt)
                nxt = pages[nxt].next
        return looping

    def _compile(self, number: int) -> _CompiledPage:
        compiled = self._compiled.get(number)
        if compiled is None:
            compiled = self._compiled[number] = _CompiledPage(self.motion_set.pages[number], self._index)
        return compiled

    def _enter_page(self, number: int) -> None:
        self._page = self._compile(number)
        self._passes_left = self._page.page.repeat
        self._step_i = 0
        slopes = self._page.slopes
        if slopes and slopes != self._last_slopes:
            self._slopes_pending = dict(slopes)
            self._last_slopes = slopes

    def _choose_next(self, completions: int) -> tuple[int, bool]:
        """(page to play after this pass or 0, whether it is a repeat pass), given `completions` at that point."""
        page = self._page.page
        reached = self._count > 0 and completions >= self._count
        if self._stopping or self._stop_requested or reached:
            target = page.exit
            if target in self._stop_visited or target == page.number:
                target = 0  # an exit chain that loops would never end
            return (target if target in self.motion_set.pages else 0), False
        if self._passes_left > 1:
            return page.number, True
        return (page.next if page.next in self.motion_set.pages else 0), False

    def _page_pass_done(self) -> None:
        page = self._page.page
        if page.number in self.looping_pages:
            self._completions += 1
        self._events.append(PlaybackEvent("page_end", page.number, None, self._completions))
        nxt, is_repeat = self._choose_next(self._completions)
        if self._stop_requested or (self._count and self._completions >= self._count):
            self._stopping = True
            self._stop_visited.add(page.number)
        if nxt == 0:
            self._finish(MotionResult.STOPPED if self._stop_requested else MotionResult.COMPLETED)
        elif is_repeat:
            self._passes_left -= 1
            self._step_i = 0
            self._begin_step()
        else:
            self._enter_page(nxt)
            self._begin_step()

    def _finish(self, result: MotionResult) -> None:
        self._active = False
        self._rows = []
        self._row_i = 0
        self._pause_left = 0
        self._events.append(PlaybackEvent("done", self._start_page, result, self._completions))

    def _step_done(self) -> None:
        self._step_i += 1
        if self._step_i < len(self._page.page.steps):
            self._begin_step()
        else:
            self._page_pass_done()

    # ---- one step ---------------------------------------------------------------------------------------------

    def _begin_step(self) -> None:
        compiled = self._page
        i = self._step_i
        prev = self._target
        if i + 1 < len(compiled.targets):
            nxt = -1
        else:
            nxt, _repeat = self._choose_next(self._completions + (compiled.page.number in self.looping_pages))
        # The step's key is a function of the key the present target and velocity came from and of (page, step,
        # next page): the arrays below gave it the first time; while its plan is kept, the key and target come
        # from there (a walk repeats the same steps from the same states).
        state = self._state
        hop = None if state is None else self._hops.get((state, compiled.page.number, i, nxt))
        plan = None if hop is None else self._plans.pop(hop[0], None)
        if plan is not None:
            key, cur = hop
        else:
            row = compiled.targets[i]
            cur = np.where(np.isnan(row), prev, row)
            cur.flags.writeable = False  # the next target of every engine whose hop leads here
            disp = cur - prev
            v_in = np.where(np.sign(self._velocity) == np.sign(disp), self._velocity, 0.0)
            # Walking pages repeat the same steps from the same state, so planned steps are memoised.
            key = (compiled.page.number, i, nxt, prev.tobytes(), v_in.tobytes())
            plan = self._plans.pop(key, None)  # re-inserted below: the dict's order is least recently used first
            if plan is None:
                plan = self._plan_step(compiled, i, nxt, prev, cur, disp, v_in)
                if len(self._plans) >= self._shelf.kept():
                    self._plans.pop(next(iter(self._plans)))
            if state is not None:
                if len(self._hops) >= self._shelf.kept():
                    self._hops.pop(next(iter(self._hops)))
                self._hops[(state, compiled.page.number, i, nxt)] = (key, cur)
        self._plans[key] = plan
        self._rows, self._velocity, self._pause_left = plan
        self._row_i = 0
        self._step_start = prev
        self._target = cur
        self._state = key

    def _plan_step(self, compiled: _CompiledPage, i: int, nxt: int, prev: np.ndarray, cur: np.ndarray,
                   disp: np.ndarray, v_in: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        move_ticks, pause_ticks = compiled.schedule[i]
        if nxt < 0:
            next_row = compiled.targets[i + 1]
        else:
            next_row = self._compile(nxt).targets[0] if nxt else None
        if next_row is None:
            zero_finish = np.ones(len(cur), dtype=bool)
        else:
            following = np.where(np.isnan(next_row), cur, next_row)
            continues = ((prev < cur) & (cur < following)) | ((prev > cur) & (cur > following))
            zero_finish = ~continues | (pause_ticks > 0)
        x, v_out = trapezoid_offsets(disp, v_in, zero_finish, move_ticks, compiled.page.accel)
        positions = prev + x
        positions[-1] = cur
        # Kept as a uint16 array, not lists of ints: a cached plan is then ~40 bytes a tick instead of ~700, and a
        # long mission's 1024 cached plans per robot stay a few megabytes (the soak saw lists grow RSS by 47 MiB).
        rows = np.minimum(np.maximum(np.rint(positions + self._offsets), 0), self._pmax).astype(np.uint16)  # = np.clip
        rows.flags.writeable = False
        v_out.flags.writeable = False
        return rows, v_out, pause_ticks
