"""The project's own motion file: JSON that a person can diff and review (docs/motion-format.md).

Strict on purpose: unknown keys are errors, because a misspelt "pasue" silently ignored is a robot that falls.
Saving is atomic (temporary file in the same directory, fsync, rename) so a crash never leaves half a file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from bridge.atomic_file import atomic_write
from bridge.limits import MAX_JSON_BYTES, JsonError, loads_json, read_input

from .model import COMMAND_KINDS, DEFAULT_ACCEL_TICKS, MotionFormatError, MotionPage, MotionSet, MotionStep

FORMAT_NAME = "maslam-motion"
FORMAT_VERSION = 1
_TOP_KEYS = {"format", "version", "name", "joints", "commands", "pages"}
_PAGE_KEYS = {"number", "name", "next", "exit", "repeat", "speed_rate", "accel", "compliance", "steps"}
_STEP_KEYS = {"positions", "pause", "time"}


def load_project(path: str | os.PathLike[str]) -> tuple[MotionSet, list[str]]:
    path = Path(path)
    data = read_input(path, "a motion file", MAX_JSON_BYTES, lambda file, what: MotionFormatError(what, file=file))
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MotionFormatError(f"not UTF-8 text (byte {exc.start})", file=str(path)) from None
    return parse_project(text, str(path))


def parse_project(text: str, source: str = "<string>") -> tuple[MotionSet, list[str]]:
    try:
        doc = loads_json(text, source)  # bounded integers, finite numbers, bounded nesting (bridge.limits)
    except JsonError as exc:
        what = exc.what.removeprefix("not JSON: ")
        raise MotionFormatError(f"invalid JSON: {what}", file=source, line=exc.line) from None
    return from_document(doc, source)


def _int_key(key: str, what: str, source: str, page: int | None = None, step: int | None = None) -> int:
    try:
        return int(key)
    except (TypeError, ValueError):
        raise MotionFormatError(f"{what} key {key!r} is not a joint ID", file=source, page=page, step=step) from None


def _check_keys(obj: Any, allowed: set[str], what: str, source: str, page: int | None = None,
                step: int | None = None, required: tuple[str, ...] = ()) -> None:
    if not isinstance(obj, dict):
        raise MotionFormatError(f"{what} must be an object, got {type(obj).__name__}", file=source, page=page,
                                step=step)
    unknown = sorted(set(obj) - allowed)
    if unknown:
        raise MotionFormatError(f"unknown {what} keys {unknown} (allowed: {sorted(allowed)})", file=source,
                                page=page, step=step)
    missing = [key for key in required if key not in obj]
    if missing:
        raise MotionFormatError(f"{what} is missing {missing}", file=source, page=page, step=step)


def from_document(doc: Any, source: str = "<document>") -> tuple[MotionSet, list[str]]:
    """Build and validate a MotionSet from parsed JSON; (set, warnings)."""
    _check_keys(doc, _TOP_KEYS, "top-level", source, required=("format", "version", "joints", "pages"))
    if doc["format"] != FORMAT_NAME:
        raise MotionFormatError(f"format is {doc['format']!r}, expected {FORMAT_NAME!r}", file=source)
    if doc["version"] != FORMAT_VERSION:
        raise MotionFormatError(f"version {doc['version']!r} is not supported (only {FORMAT_VERSION})", file=source)
    joints = doc["joints"]
    if not isinstance(joints, list):
        raise MotionFormatError("joints must be a list of servo IDs", file=source)
    commands = doc.get("commands", {})
    if not isinstance(commands, dict):
        raise MotionFormatError("commands must be an object {kind: page}", file=source)
    if not isinstance(doc["pages"], list):
        raise MotionFormatError("pages must be a list", file=source)
    pages: dict[int, MotionPage] = {}
    for index, raw in enumerate(doc["pages"]):
        page = _page_from(raw, index, source)
        if page.number in pages:
            raise MotionFormatError("duplicate page number", file=source, page=page.number)
        pages[page.number] = page
    name = doc.get("name", "")
    if not isinstance(name, str):
        raise MotionFormatError("name must be a string", file=source)
    motion_set = MotionSet(name=name, joints=joints, pages=pages, commands=dict(commands), source=source,
                           page_blocks=len(pages))
    motion_set.validate()
    warnings = [f"command {kind!r} is not one of the phone's motion kinds {list(COMMAND_KINDS)}"
                for kind in motion_set.commands if kind not in COMMAND_KINDS]
    return motion_set, warnings + motion_set.dangling_links()


def _page_from(raw: Any, index: int, source: str) -> MotionPage:
    number = raw.get("number") if isinstance(raw, dict) else None
    label = number if isinstance(number, int) else None
    if label is None:
        _check_keys(raw, _PAGE_KEYS, f"pages[{index}]", source, required=("number",))
        raise MotionFormatError(f"pages[{index}]: number must be an integer, got {number!r}", file=source)
    _check_keys(raw, _PAGE_KEYS, "page", source, page=label, required=("number", "steps"))
    if not isinstance(raw["steps"], list):
        raise MotionFormatError("steps must be a list", file=source, page=label)
    steps = []
    for step_no, step in enumerate(raw["steps"], start=1):
        _check_keys(step, _STEP_KEYS, "step", source, page=label, step=step_no, required=("positions", "time"))
        if not isinstance(step["positions"], dict):
            raise MotionFormatError("positions must be an object {id: position}", file=source, page=label,
                                    step=step_no)
        positions = {_int_key(k, "positions", source, label, step_no): v for k, v in step["positions"].items()}
        steps.append(MotionStep(positions=positions, pause=step.get("pause", 0), time=step["time"]))
    compliance = raw.get("compliance", {})
    if not isinstance(compliance, dict):
        raise MotionFormatError("compliance must be an object {id: level}", file=source, page=label)
    return MotionPage(
        number=number, steps=steps, name=raw.get("name", ""), next=raw.get("next", 0), exit=raw.get("exit", 0),
        repeat=raw.get("repeat", 1), speed_rate=raw.get("speed_rate", 1.0), accel=raw.get("accel", DEFAULT_ACCEL_TICKS),
        compliance={_int_key(k, "compliance", source, label): v for k, v in compliance.items()},
    )


def to_document(motion_set: MotionSet) -> dict[str, Any]:
    """The JSON document for a set; positions/compliance keyed by ID strings, pages in number order."""
    pages = []
    for number in sorted(motion_set.pages):
        page = motion_set.pages[number]
        pages.append({
            "number": page.number, "name": page.name, "next": page.next, "exit": page.exit, "repeat": page.repeat,
            "speed_rate": page.speed_rate, "accel": page.accel,
            "compliance": {str(k): v for k, v in sorted(page.compliance.items())},
            "steps": [{"positions": {str(k): v for k, v in sorted(step.positions.items())}, "pause": step.pause,
                       "time": step.time} for step in page.steps],
        })
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "name": motion_set.name,
            "joints": list(motion_set.joints), "commands": dict(motion_set.commands), "pages": pages}


def dumps_project(motion_set: MotionSet) -> str:
    """Compact-ish JSON: one line per step so diffs show which key frame changed."""
    doc = to_document(motion_set)
    lines = ["{"]
    for key in ("format", "version", "name", "joints", "commands"):
        lines.append(f"  {json.dumps(key)}: {json.dumps(doc[key])},")
    lines.append('  "pages": [')
    for p_index, page in enumerate(doc["pages"]):
        head = {k: v for k, v in page.items() if k != "steps"}
        lines.append("    " + json.dumps(head)[:-1] + ', "steps": [')
        for s_index, step in enumerate(page["steps"]):
            comma = "," if s_index + 1 < len(page["steps"]) else ""
            lines.append("      " + json.dumps(step) + comma)
        lines.append("    ]}" + ("," if p_index + 1 < len(doc["pages"]) else ""))
    lines.append("  ]")
    lines.append("}")
    return "\n".join(lines) + "\n"


def save_project(motion_set: MotionSet, path: str | os.PathLike[str]) -> None:
    """Validate, then write atomically: readers see the old file or the new one, never a mix."""
    motion_set.validate()
    text = dumps_project(motion_set)
    path = Path(path)
    atomic_write(Path(path), text.encode("utf-8"))
