"""One entry point for every motion file: the format is recognised from the content, not trusted from the name.

Content decides because files get renamed (a RoboPlus export saved as .txt is still a RoboPlus file); the
extension only breaks ties for content that looks like nothing known, to word the error.
"""

from __future__ import annotations

import os
from pathlib import Path

from bridge.limits import read_input

from .model import MotionFormatError, MotionSet
from .motion512 import looks_like_motion512, parse_motion512
from .mtn import BOM, parse_mtn
from .project_format import parse_project

FORMATS = ("project", "mtn", "motion512")
# A full RoboPlus file is ~300 KB, Motion512 128 KB, the project's own set 200 KB: 16 MB is generous.
MAX_MOTION_BYTES = 16 * 1024 * 1024


def detect_format(data: bytes) -> str | None:
    head = data[:64]
    if head.startswith(BOM):
        head = head[len(BOM):]
    stripped = head.lstrip()
    if stripped.startswith(b"type=motion"):
        return "mtn"
    if stripped.startswith(b"{"):
        return "project"
    if looks_like_motion512(data):
        return "motion512"
    return None


def load_motion_file(path: str | os.PathLike[str]) -> tuple[MotionSet, list[str]]:
    """(MotionSet, warnings) from a project JSON, RoboPlus .mtn or Motion512 file; MotionFormatError if bad."""
    path = Path(path)
    data = read_input(path, "a motion file", MAX_MOTION_BYTES,  # a directory, a FIFO or 1 GB: refused unread
                      lambda file, what: MotionFormatError(what, file=file))
    kind = detect_format(data)
    if kind == "mtn":
        return parse_mtn(data, str(path), name=path.stem)
    if kind == "motion512":
        return parse_motion512(data, str(path), name=path.stem)
    if kind == "project":
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise MotionFormatError(f"not UTF-8 text (byte {exc.start})", file=str(path)) from None
        return parse_project(text, str(path))
    hint = {".mtn": "a RoboPlus file starts with type=motion", ".json": "a project file is a JSON object",
            ".bin": f"a Motion512 file is exactly {256 * 512} bytes (this one is {len(data)})"}
    extra = hint.get(path.suffix.lower(), "expected project JSON, RoboPlus .mtn or Motion512")
    raise MotionFormatError(f"not a motion file I know ({extra})", file=str(path))
