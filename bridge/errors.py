"""The one error tree of maslam: every failure a user can cause or meet is a `MaslamError` of one of five kinds.

It lives in `bridge/` because bridge is the box every other box may import (and it imports no box itself), so an
arena parser in `world/`, a motion loader in `firmware_emu/` and a team codec in `phone_app/` can share the tree
without importing each other. The kinds are what the command line needs to tell apart (`tools.errors` maps them
to exit codes in one place); each subclass adds only where it happened, never a new kind.

The kinds that are about bad values also derive from `ValueError`, and the link kind from `OSError` where a
stream is involved, so callers that catch the builtin families keep working.
"""

from __future__ import annotations

__all__ = [
    "DeviceError",
    "FileFormatError",
    "FrameError",
    "LinkError",
    "MaslamError",
    "ProtocolError",
    "UsageError",
]


class MaslamError(Exception):
    """Anything maslam reports to a user; the message says what and where, on one line."""


class UsageError(MaslamError, ValueError):
    """A bad command-line value or option (an endpoint, a range, a combination of flags)."""


class FileFormatError(MaslamError, ValueError):
    """An input file that is not what its format says: the message names the file and the place in it."""


class ProtocolError(MaslamError, ValueError):
    """Bytes or a message that break a wire protocol's rules (counted and dropped by engines, raised by codecs)."""


class FrameError(ProtocolError):
    """Bytes that do not form a valid frame of their link layer (IrLAP, L2CAP): what is wrong and at which byte."""


class LinkError(MaslamError):
    """A link that is closed, lost, or whose peer never answered or went away."""


class DeviceError(MaslamError):
    """A device (a controller, a servo, a port) that is absent, of the wrong kind, refused, or vanished mid-way."""
