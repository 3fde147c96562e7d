"""Motion pages and their playback: the project's JSON, RoboPlus .mtn and Motion512 files in; goal positions out.

`load_motion_file(path) -> (MotionSet, warnings)` reads any of the three formats; `PlaybackEngine` plays a set.
"""

from .loader import detect_format, load_motion_file
from .model import MotionFormatError, MotionPage, MotionSet, MotionStep
from .playback import PlaybackBusyError, PlaybackEngine, PlaybackEvent, UnknownPageError

__all__ = [
    "detect_format", "load_motion_file",
    "MotionFormatError", "MotionPage", "MotionSet", "MotionStep",
    "PlaybackBusyError", "PlaybackEngine", "PlaybackEvent", "UnknownPageError",
]
