"""RoboPlus Motion text files (.mtn, versions 1.00 and 1.01), read into the common model.

The file is line-oriented text wrapped in an envelope: an optional UTF-8 BOM in front and a 2-byte checksum
trailer after the last `page_end` line. RoboPlus refuses a file whose trailer is wrong, so we check it whenever
it is there; files passed around by hand often lose the BOM or the trailer or gain a newline, so those are
reported as warnings rather than refused. Format notes: docs/motion-format.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .model import (
    MAX_COMPLIANCE_LEVEL,
    MAX_STEPS_PER_PAGE,
    MAX_TICKS_PER_FIELD,
    TICK_S,
    MotionFormatError,
    MotionPage,
    MotionSet,
    MotionStep,
)

BOM = b"\xef\xbb\xbf"
SLOTS = 26  # servo slots per line; index = servo ID, slot 0 unused
PAGE_BLOCKS = 255
VERSIONS = ("1.00", "1.01")
_PAGE_END = b"page_end"


@dataclass(frozen=True)
class Envelope:
    """What surrounds the text: BOM, where the text ends, and the trailer if any."""

    bom: bool
    text_end: int  # offset just after the last page_end line (start of the trailer)
    trailer: int | None  # big-endian 16-bit value, None when missing
    newline_after_trailer: bool
    computed: int  # ~(16-bit sum of every byte before the trailer, BOM included — real or assumed)
    computed_without_bom: int | None  # when the BOM is missing: the sum over the bytes actually there

    @property
    def trailer_ok(self) -> bool | None:
        if self.trailer is None:
            return None
        return self.trailer in (self.computed, self.computed_without_bom)


def checksum(data: bytes) -> int:
    """The RoboPlus trailer value for the bytes before it: ~(sum of bytes mod 2^16)."""
    return ~sum(data) & 0xFFFF


def _line_of(data: bytes, offset: int) -> int:
    return data.count(b"\n", 0, offset) + 1


def read_envelope(data: bytes, source: str = "<bytes>") -> Envelope:
    bom = data.startswith(BOM)
    end = data.rfind(_PAGE_END)
    if end < 0:
        raise MotionFormatError("no page_end line: not a RoboPlus motion file", file=source)
    end += len(_PAGE_END)
    if data.startswith(b"\r\n", end):
        end += 2
    elif data.startswith(b"\n", end):
        end += 1
    elif end != len(data):
        raise MotionFormatError("the last page_end is not followed by a line break", file=source,
                                line=_line_of(data, end))
    tail = data[end:]
    body = data[:end]
    trailer, newline_after = None, False
    sums = {checksum(body), checksum(BOM + body)}
    if not tail.strip(b" \t\r\n") and not (len(tail) == 2 and int.from_bytes(tail, "big") in sums):
        pass  # only blank lines after the last page: no trailer (a 2-byte blank tail counts only if it checks)
    elif len(tail) == 2:
        trailer = int.from_bytes(tail, "big")
    elif len(tail) in (3, 4) and tail[2:] in (b"\n", b"\r\n"):
        trailer, newline_after = int.from_bytes(tail[:2], "big"), True
    else:
        raise MotionFormatError(f"{len(tail)} unexpected bytes after the last page_end (a trailer is 2 bytes)",
                                file=source, line=_line_of(data, end))
    if bom:
        return Envelope(True, end, trailer, newline_after, checksum(body), None)
    return Envelope(False, end, trailer, newline_after, checksum(BOM + body), checksum(body))


def parse_mtn(data: bytes, source: str = "<bytes>", name: str = "") -> tuple[MotionSet, list[str]]:
    """Parse a whole file; (MotionSet, warnings). Raises MotionFormatError with the line number on bad content."""
    envelope = read_envelope(data, source)
    warnings: list[str] = []
    if not envelope.bom:
        warnings.append("no UTF-8 BOM (RoboPlus writes one); trailer checked as if it were there")
    if envelope.trailer is None:
        warnings.append("no checksum trailer after the last page_end (RoboPlus would refuse this file)")
    else:
        if not envelope.trailer_ok:
            raise MotionFormatError(
                f"trailer 0x{envelope.trailer:04X} does not match the checksum 0x{envelope.computed:04X}",
                file=source, line=_line_of(data, envelope.text_end))
        if envelope.trailer != envelope.computed:
            warnings.append("trailer matches only the bytes without a BOM")
        if envelope.newline_after_trailer:
            warnings.append("a newline follows the trailer")
    start = len(BOM) if envelope.bom else 0
    raw = data[start:envelope.text_end]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MotionFormatError(f"not UTF-8 text (byte 0x{raw[exc.start]:02X})", file=source,
                                line=_line_of(raw, exc.start)) from None
    parser = _MtnParser(source, warnings)
    for number, line in enumerate(text.splitlines(), start=1):
        parser.feed(number, line.strip())
    return parser.finish(name), warnings


class _MtnParser:
    """Line state machine: header keys, then page blocks; one method per line kind."""

    def __init__(self, source: str, warnings: list[str]) -> None:
        self.source = source
        self.warnings = warnings
        self.header: dict[str, str] = {}
        self.enable: list[int] | None = None
        self.blocks = 0
        self.pages: dict[int, MotionPage] = {}
        self.in_page = False
        self.line = 0
        self._page: dict | None = None

    def fail(self, what: str) -> None:
        page = self.blocks if self.in_page else None
        raise MotionFormatError(what, file=self.source, line=self.line, page=page)

    def feed(self, number: int, line: str) -> None:
        self.line = number
        if not line:
            return
        if line in ("page_begin", "page_end"):
            (self._begin if line == "page_begin" else self._end)()
            return
        key, sep, value = line.partition("=")
        if not sep:
            self.fail(f"expected key=value, got {line[:40]!r}")
        if self.in_page:
            handler = {"name": self._name, "compliance": self._compliance, "play_param": self._play_param,
                       "step": self._step}.get(key)
            if handler is None:
                self.fail(f"unknown page key {key!r}")
            handler(value)
        else:
            self._header(key, value.strip())

    def _header(self, key: str, value: str) -> None:
        if self.blocks:
            self.fail(f"{key}= between pages")
        if key == "type":
            if value != "motion":
                self.fail(f"type={value}, expected type=motion")
        elif key == "version":
            if value not in VERSIONS:
                self.fail(f"version {value} not supported (only {', '.join(VERSIONS)})")
        elif key == "enable":
            self.enable = self._ints(value, "enable", 0, 1)
        elif key == "motor_type":
            self._ints(value, "motor_type", 0, 255)
        else:
            self.fail(f"unknown header key {key!r}")
        if key in self.header:
            self.fail(f"{key}= given twice")
        if not self.header and key != "type":
            self.fail("the first line must be type=motion")
        self.header[key] = value

    def _ints(self, value: str, what: str, low: int, high: int, count: int = SLOTS) -> list[int]:
        fields = value.split()
        if len(fields) != count:
            self.fail(f"{what} needs {count} values, got {len(fields)}")
        try:
            numbers = [int(f) for f in fields]
        except ValueError:
            self.fail(f"{what} values must be integers")
        bad = [(i, n) for i, n in enumerate(numbers) if not low <= n <= high]
        if bad:
            self.fail(f"{what}[{bad[0][0]}] = {bad[0][1]} is outside {low}..{high}")
        return numbers

    def _begin(self) -> None:
        if self.in_page:
            self.fail("page_begin inside a page (missing page_end)")
        for key in ("type", "version", "enable"):
            if key not in self.header:
                self.fail(f"header has no {key}= line before the first page")
        if self.header["version"] == "1.01" and "motor_type" not in self.header:
            self.warnings.append("version 1.01 file without a motor_type line")
        self.blocks += 1
        if self.blocks > PAGE_BLOCKS:
            self.fail(f"more than {PAGE_BLOCKS} page blocks")
        self.in_page = True
        self._page = {"name": None, "compliance": None, "play": None, "steps": [], "line": self.line}

    def _name(self, value: str) -> None:
        self._page["name"] = value.strip()

    def _compliance(self, value: str) -> None:
        self._page["compliance"] = self._ints(value, "compliance", 0, MAX_COMPLIANCE_LEVEL)

    def _play_param(self, value: str) -> None:
        fields = value.split()
        if len(fields) != 5:
            self.fail(f"play_param needs NEXT EXIT REPEAT SPEED_RATE INERTIAL_FORCE, got {len(fields)} values")
        try:
            nxt, ext, repeat, inertial = int(fields[0]), int(fields[1]), int(fields[2]), int(fields[4])
            rate = float(fields[3])
        except ValueError:
            self.fail(f"play_param values must be numbers: {value.strip()!r}")
        for what, number, high in (("NEXT", nxt, 255), ("EXIT", ext, 255), ("REPEAT", repeat, 255),
                                   ("INERTIAL_FORCE", inertial, 255)):
            if not 0 <= number <= high:
                self.fail(f"play_param {what} = {number} is outside 0..{high}")
        if not math.isfinite(rate) or not 0.01 <= rate <= 16:
            self.fail(f"play_param SPEED_RATE = {fields[3]} is outside 0.01..16")
        self._page["play"] = (nxt, ext, repeat, rate, inertial)

    def _seconds_to_ticks(self, text: str, what: str) -> int:
        try:
            seconds = float(text)
        except ValueError:
            self.fail(f"{what} {text!r} is not a number of seconds")
        if not math.isfinite(seconds) or seconds < 0:
            self.fail(f"{what} {text!r} must be a non-negative number of seconds")
        if seconds > 2 * MAX_TICKS_PER_FIELD * TICK_S:  # before dividing: 1e308 / TICK_S is infinite
            self.fail(f"{what} {text} s is longer than {MAX_TICKS_PER_FIELD} ticks "
                      f"({MAX_TICKS_PER_FIELD * TICK_S:.3f} s)")
        ticks = round(seconds / TICK_S)
        if ticks > MAX_TICKS_PER_FIELD:
            longest = MAX_TICKS_PER_FIELD * TICK_S
            self.fail(f"{what} {text} s is longer than {MAX_TICKS_PER_FIELD} ticks ({longest:.3f} s)")
        if abs(ticks * TICK_S - seconds) > 0.0005:
            self.warnings.append(f"line {self.line}: {what} {text} s is not a whole number of 8 ms ticks; "
                                 f"using {ticks}")
        return ticks

    def _step(self, value: str) -> None:
        fields = value.split()
        if len(fields) != SLOTS + 2:
            self.fail(f"step needs {SLOTS} positions, PAUSE and TIME ({SLOTS + 2} values), got {len(fields)}")
        positions = self._ints(" ".join(fields[:SLOTS]), "step position", 0, 1023)
        pause = self._seconds_to_ticks(fields[SLOTS], "PAUSE")
        time = self._seconds_to_ticks(fields[SLOTS + 1], "TIME")
        if len(self._page["steps"]) == MAX_STEPS_PER_PAGE:
            self.fail(f"more than {MAX_STEPS_PER_PAGE} steps in a page")
        self._page["steps"].append((positions, pause, time))

    def _end(self) -> None:
        if not self.in_page:
            self.fail("page_end without page_begin")
        page = self._page
        for key in ("name", "compliance", "play"):
            if page[key] is None:
                self.fail(f"page has no {'play_param' if key == 'play' else key}= line")
        self.in_page = False
        if not page["steps"]:
            return
        joints = self._joints()
        nxt, ext, repeat, rate, inertial = page["play"]
        if repeat == 0:
            self.line = page["line"]
            self.in_page = True
            self.fail("REPEAT is 0 on a page with steps")
        compliance = {j: page["compliance"][j] for j in joints}
        if any(level == 0 for level in compliance.values()):
            self.line = page["line"]
            self.in_page = True
            self.fail("compliance level 0 on an enabled joint (levels are 1..7)")
        steps = [MotionStep({j: positions[j] for j in joints}, pause=pause, time=time)
                 for positions, pause, time in page["steps"]]
        self.pages[self.blocks] = MotionPage(self.blocks, steps, name=page["name"], next=nxt, exit=ext,
                                             repeat=repeat, speed_rate=rate, accel=inertial, compliance=compliance)

    def _joints(self) -> list[int]:
        return [slot for slot in range(1, SLOTS) if self.enable[slot]]

    def finish(self, name: str) -> MotionSet:
        if self.in_page:
            self.fail("file ends inside a page (missing page_end)")
        if self.blocks != PAGE_BLOCKS:
            raise MotionFormatError(f"{self.blocks} page blocks; a RoboPlus motion file has exactly {PAGE_BLOCKS}",
                                    file=self.source)
        if self.enable[0]:
            self.warnings.append("enable flag set for slot 0, which is not a servo ID; ignored")
        motion_set = MotionSet(name=name, joints=self._joints(), pages=self.pages, source=self.source,
                               page_blocks=self.blocks)
        motion_set.validate()
        self.warnings.extend(motion_set.dangling_links())
        return motion_set
