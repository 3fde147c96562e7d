"""Limits for every input file, checked before the expensive part, and errors that fit on one line.

Why: a parser is only as safe as its worst input. On main a 3000 x 3000 PNG arena was classified pixel by pixel
for 30 s before the team codec refused it, a 5000-digit JSON integer ended in Python's own "Exceeds the limit"
traceback, `1e308` as a step time overflowed later in playback, and a directory given as a file was an
IsADirectoryError. Here each loader first asks `read_input` (a regular file, not larger than its format can ever
need), parses JSON with `loads_json` (bounded integers, finite floats, no NaN/Infinity literals, bounded nesting),
and names the file and place in a `FileFormatError` (exit 2). `capped` keeps lists of problems to one line.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
from collections.abc import Callable, Sequence
from pathlib import Path

from bridge.errors import FileFormatError

__all__ = ["JsonError", "MAX_INT_DIGITS", "MAX_JSON_BYTES", "capped", "finite_number", "loads_json", "read_input"]

MAX_JSON_BYTES = 16 * 1024 * 1024  # the project's motion set is 200 KB; a servo or controller config a few KB
MAX_INT_DIGITS = 20  # any integer our formats hold fits in a signed 64-bit number
MAX_JSON_DEPTH = 64  # our documents nest 5 deep


class JsonError(FileFormatError):
    """Bad JSON or JSON beyond our limits; `line` (1-based, None if unknown) and `what` let a format's own error
    class reword it."""

    def __init__(self, source: str, line: int | None, col: int | None, what: str) -> None:
        where = f"{source}:{line}:{col}" if line is not None else source
        super().__init__(f"{where}: {what}")
        self.line, self.col, self.what = line, col, what


class _JsonLimit(ValueError):
    def __init__(self, what: str, token: str) -> None:
        super().__init__(what)
        self.token = token


def capped(items: Sequence[str], limit: int = 5, total: int | None = None) -> str:
    """`a, b, c and 1,590 more`: a list of problems that stays one readable line (`total`: how many there are, when
    only the first few were formatted)."""
    shown = ", ".join(items[:limit])
    rest = (len(items) if total is None else total) - min(limit, len(items))
    return f"{shown} and {rest:,} more" if rest > 0 else shown


def read_input(path: str | os.PathLike[str], what: str, max_bytes: int,
               error: Callable[[str, str], FileFormatError] | None = None) -> bytes:
    """The bytes of `path`, or a FileFormatError naming it: missing, a directory, not a regular file, or larger
    than `max_bytes` (checked from stat, before reading anything). `error(path, what_is_wrong)` builds a format's
    own error class instead."""
    try:
        return _read_input(Path(path), what, max_bytes)
    except _InputError as exc:
        if error is None:
            raise FileFormatError(f"{path}: {exc}") from None
        raise error(str(path), str(exc)) from None


class _InputError(Exception):
    pass


def _read_input(p: Path, what: str, max_bytes: int) -> bytes:
    try:
        st = p.stat()
    except OSError as exc:
        raise _InputError(f"cannot read {what}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise _InputError(f"is a directory, expected {what}")
    if not stat.S_ISREG(st.st_mode):
        raise _InputError(f"not a regular file, expected {what}")
    if st.st_size > max_bytes:
        raise _InputError(f"{st.st_size:,} bytes, more than the {max_bytes:,} {what} may have")
    try:
        with open(p, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise _InputError(f"cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > max_bytes:  # grew since stat
        raise _InputError(f"more than the {max_bytes:,} bytes {what} may have")
    return data


def _line_col(text: str, index: int) -> tuple[int, int]:
    line = text.count("\n", 0, index) + 1
    return line, index - (text.rfind("\n", 0, index) + 1) + 1


def _parse_int(token: str) -> int:
    if len(token.lstrip("-")) > MAX_INT_DIGITS:
        raise _JsonLimit(f"integer of {len(token.lstrip('-')):,} digits (at most {MAX_INT_DIGITS})", token[:24])
    return int(token)


def _parse_float(token: str) -> float:
    value = float(token)
    if not math.isfinite(value):
        raise _JsonLimit(f"number {token[:24]}{'...' if len(token) > 24 else ''} is not finite", token[:24])
    return value


def _parse_constant(token: str) -> float:
    raise _JsonLimit(f"{token} is not a number JSON allows", token)


def _depth_ok(text: str) -> int:
    """The deepest nesting of [ and { outside strings, without recursion (json's own recursion would overflow)."""
    depth = deepest = 0
    for m in re.finditer(r'"(?:[^"\\]|\\.)*"|[\[\]{}]', text):
        tok = m.group()
        if tok in "[{":
            depth += 1
            if depth > MAX_JSON_DEPTH:
                return m.start()
            deepest = max(deepest, depth)
        elif tok in "]}":
            depth -= 1
    return -1


def loads_json(data: bytes | str, source: str) -> object:
    """JSON from a file's bytes, with our limits; a FileFormatError `source:line:col: what` otherwise."""
    if isinstance(data, bytes):
        try:
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise JsonError(source, None, None, f"byte {exc.start}: not UTF-8 text (is it a binary file?)") from None
    else:
        text = data
    if not text.strip():
        raise JsonError(source, None, None, "empty file, expected a JSON document")
    too_deep = _depth_ok(text)
    if too_deep >= 0:
        line, col = _line_col(text, too_deep)
        raise JsonError(source, line, col, f"nested too deeply (more than {MAX_JSON_DEPTH} levels)")
    try:
        return json.loads(text, parse_int=_parse_int, parse_float=_parse_float, parse_constant=_parse_constant)
    except json.JSONDecodeError as exc:
        raise JsonError(source, exc.lineno, exc.colno, f"not JSON: {exc.msg}") from None
    except _JsonLimit as exc:
        index = text.find(exc.token)
        line, col = _line_col(text, max(index, 0))
        raise JsonError(source, line, col, str(exc)) from None
    except RecursionError:  # pragma: no cover - the depth check comes first
        raise JsonError(source, None, None, "nested too deeply") from None


def finite_number(value: object, lo: float, hi: float, where: str) -> float:
    """A real number in lo..hi (not bool, not NaN or infinite), or a FileFormatError naming `where`."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise FileFormatError(f"{where}: {value!r} is not a number")
    if isinstance(value, int) and abs(value) >= 10**MAX_INT_DIGITS:
        raise FileFormatError(f"{where}: an integer of more than {MAX_INT_DIGITS} digits")
    if not math.isfinite(value) or not lo <= value <= hi:
        raise FileFormatError(f"{where}: {value!r} is not a finite number in {lo:g}..{hi:g}")
    return float(value)
