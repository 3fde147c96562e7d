"""Motion pages as the controller plays them, independent of the file they came from.

Every loader (project JSON, RoboPlus .mtn, Motion512) produces these objects, so the playback engine, the flash
image and `maslam motion info` see one model. Times are integer ticks (8 ms units, the controller's motion tick)
because every source format stores them that way; the speed rate is applied only when a page is scheduled
(see `schedule`), so what is stored is what the file said.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

from bridge.errors import FileFormatError

MAX_STEPS_PER_PAGE = 7  # both RoboPlus and Motion512 pages hold at most 7 key frames
MAX_PAGE_NUMBER = 255
MAX_TICKS_PER_FIELD = 255  # pause and time are bytes in 8 ms units on the controller
TICK_S = 0.008
DEFAULT_ACCEL_TICKS = 32
MAX_COMPLIANCE_LEVEL = 7  # slope = 1 << level; the AX-12A slope register tops out at 128 (level 7)
COMMAND_KINDS = (
    "forward", "back", "turn_left", "turn_right", "side_left", "side_right",
    "crawl", "stand", "getup_front", "getup_back",
)


class MotionFormatError(FileFormatError):
    """A motion file or motion set that cannot be played; the message says file, page, step, line and what."""

    def __init__(self, what: str, *, file: str | None = None, page: int | None = None, step: int | None = None,
                 line: int | None = None) -> None:
        self.what, self.file, self.page, self.step, self.line = what, file, page, step, line
        where = []
        if file:
            where.append(str(file) + (f":{line}" if line is not None else ""))
        elif line is not None:
            where.append(f"line {line}")
        if page is not None:
            where.append(f"page {page}")
        if step is not None:
            where.append(f"step {step}")
        super().__init__(": ".join(where + [what]))


@dataclass(frozen=True)
class MotionStep:
    """One key frame: where the driven joints must be after `time` ticks, then `pause` ticks of holding.

    Joints absent from `positions` are not driven by this step (Motion512's 0x4000 flag) and keep their target.
    `torque_off` records Motion512's 0x2000 flag; playback does not act on it (it only sends goal positions).
    """

    positions: dict[int, int]
    pause: int = 0
    time: int = 0
    torque_off: frozenset[int] = frozenset()


@dataclass
class MotionPage:
    number: int
    steps: list[MotionStep]
    name: str = ""
    next: int = 0
    exit: int = 0
    repeat: int = 1
    speed_rate: float = 1.0
    accel: int = DEFAULT_ACCEL_TICKS
    compliance: dict[int, int] = field(default_factory=dict)

    @property
    def slopes(self) -> dict[int, int]:
        """Compliance slopes (CW = CCW) the controller writes when this page starts: slope = 1 << level."""
        return {joint: 1 << level for joint, level in self.compliance.items()}

    def schedule(self) -> list[tuple[int, int]]:
        """(move ticks, pause ticks) per step after the speed rate; see `schedule_ticks`."""
        return schedule_ticks(self.steps, self.speed_rate)

    def pass_ticks(self) -> int:
        """Ticks one pass through the page takes (all steps' move and pause ticks)."""
        return sum(move + pause for move, pause in self.schedule())

    def duration_ticks(self) -> int:
        """Ticks the page takes when played on its own: `repeat` passes, not following `next`."""
        return self.repeat * self.pass_ticks()

    def duration_s(self, tick_s: float = TICK_S) -> float:
        return self.duration_ticks() * tick_s


def rate_fraction(speed_rate: float) -> Fraction:
    """The speed rate as an exact fraction so that schedules are reproducible integer arithmetic."""
    return Fraction(speed_rate).limit_denominator(1000)


def schedule_ticks(steps: list[MotionStep], speed_rate: float) -> list[tuple[int, int]]:
    """Speed-rate rule: every stored tick (time AND pause) is divided by the rate (> 1 is faster).

    ROBOTIS's firmware scales time and pause in opposite ways; we scale both the same way so a rate of 2 plays
    the whole page, holds included, in half the time. Boundaries are rounded on the cumulative timeline
    (round half up of cumulative_ticks / rate), so a page lasts round(total / rate) ticks and per-step rounding
    errors do not accumulate. A move always takes at least one tick (a key frame cannot be reached in zero
    ticks); a boundary is never earlier than the previous one.
    """
    rate = rate_fraction(speed_rate)
    num, den = rate.numerator, rate.denominator

    def scaled(ticks: int) -> int:  # round half up of ticks / rate
        return (2 * ticks * den + num) // (2 * num)

    out: list[tuple[int, int]] = []
    stored = 0
    done = 0
    for step in steps:
        stored += step.time
        move_end = max(done + 1, scaled(stored))
        stored += step.pause
        pause_end = max(move_end, scaled(stored))
        out.append((move_end - done, pause_end - move_end))
        done = pause_end
    return out


@dataclass
class MotionSet:
    """A controller's motion memory: up to 255 pages, the joints they drive, and the command → page table.

    `pages` holds only non-empty pages (a page with at least one step); `page_blocks` is how many page blocks the
    source file had (RoboPlus files always have 255). `position_max` is 1023 for AX-12 sets and 4095 for
    DARwIn-style Motion512 sets.
    """

    name: str
    joints: list[int]
    pages: dict[int, MotionPage]
    commands: dict[str, int] = field(default_factory=dict)
    position_max: int = 1023
    page_blocks: int = 0
    source: str = ""

    def page_by_name(self, name: str) -> MotionPage:
        """The first page (lowest number) with this name; KeyError if none."""
        for number in sorted(self.pages):
            if self.pages[number].name == name:
                return self.pages[number]
        raise KeyError(f"no page named {name!r} in motion set {self.name!r}")

    def step_count(self) -> int:
        return sum(len(page.steps) for page in self.pages.values())

    def dangling_links(self) -> list[str]:
        """next/exit links to pages that are not there; playback ends at such a link, so this is a warning."""
        problems = []
        for number in sorted(self.pages):
            page = self.pages[number]
            for label, target in (("next", page.next), ("exit", page.exit)):
                if target and target not in self.pages:
                    problems.append(f"page {number}: {label} = {target} is empty or missing (playback ends there)")
        return problems

    def validate(self) -> None:
        """Raise MotionFormatError at the first thing playback could not honour."""
        file = self.source or None
        if not self.joints:
            raise MotionFormatError("no joints", file=file)
        for joint in self.joints:
            if not _is_int(joint) or not 0 <= joint <= 253:
                raise MotionFormatError(f"joint ID {joint!r} is not an integer 0..253", file=file)
        if len(set(self.joints)) != len(self.joints):
            raise MotionFormatError(f"duplicate joint IDs in {self.joints}", file=file)
        joints = set(self.joints)
        for number, page in self.pages.items():
            _validate_page(number, page, joints, self.position_max, file)
        for kind, number in self.commands.items():
            if not isinstance(kind, str) or not kind:
                raise MotionFormatError(f"command name {kind!r} is not a non-empty string", file=file)
            if not _is_int(number) or number not in self.pages:
                raise MotionFormatError(f"command {kind!r} starts at page {number}, which is empty or missing",
                                        file=file)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _validate_page(number: int, page: MotionPage, joints: set[int], position_max: int, file: str | None) -> None:
    def fail(what: str, step: int | None = None) -> None:
        raise MotionFormatError(what, file=file, page=number, step=step)

    if not _is_int(number) or not 1 <= number <= MAX_PAGE_NUMBER or page.number != number:
        fail(f"page number must be 1..{MAX_PAGE_NUMBER} and match its key (got {page.number!r})")
    if not isinstance(page.name, str):
        fail(f"name must be a string, got {page.name!r}")
    for label in ("next", "exit"):
        value = getattr(page, label)
        if not _is_int(value) or not 0 <= value <= MAX_PAGE_NUMBER:
            fail(f"{label} must be a page number 0..{MAX_PAGE_NUMBER} (0 = none), got {value!r}")
    if not _is_int(page.repeat) or not 1 <= page.repeat <= 255:
        fail(f"repeat must be 1..255, got {page.repeat!r}")
    if not isinstance(page.speed_rate, int | float) or isinstance(page.speed_rate, bool) \
            or not 0.01 <= page.speed_rate <= 16:
        fail(f"speed_rate must be a number in 0.01..16 (> 1 is faster), got {page.speed_rate!r}")
    if not _is_int(page.accel) or not 0 <= page.accel <= 255:
        fail(f"accel must be 0..255 ticks, got {page.accel!r}")
    for joint, level in page.compliance.items():
        if joint not in joints:
            fail(f"compliance for joint {joint!r}, which is not in the set's joints")
        if not _is_int(level) or not 1 <= level <= MAX_COMPLIANCE_LEVEL:
            fail(f"compliance level of joint {joint} must be 1..{MAX_COMPLIANCE_LEVEL}, got {level!r}")
    if not page.steps:
        fail("a page needs at least one step")
    if len(page.steps) > MAX_STEPS_PER_PAGE:
        fail(f"{len(page.steps)} steps; at most {MAX_STEPS_PER_PAGE} fit in a page")
    for index, step in enumerate(page.steps, start=1):
        for label in ("pause", "time"):
            value = getattr(step, label)
            if not _is_int(value) or not 0 <= value <= MAX_TICKS_PER_FIELD:
                fail(f"{label} must be 0..{MAX_TICKS_PER_FIELD} ticks of 8 ms, got {value!r}", index)
        for joint, position in step.positions.items():
            if joint not in joints:
                fail(f"position for joint {joint!r}, which is not in the set's joints", index)
            if not _is_int(position) or not 0 <= position <= position_max:
                fail(f"position of joint {joint} must be 0..{position_max}, got {position!r}", index)
