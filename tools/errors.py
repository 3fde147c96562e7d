"""How the command line reports the error tree (`bridge.errors`): one line, and one exit code per kind.

Kept apart from `tools.cli` so `python -m tools.cli` sees the same classes. Exit codes (docs/tools.md): 2 a bad
argument or input file, 3 no device or a lost link, 4 the wrong device (a `exit_code` on the class says so),
1 anything else that failed.
"""

from __future__ import annotations

from bridge.errors import DeviceError, FileFormatError, LinkError, MaslamError, UsageError

__all__ = ["MaslamError", "UsageError", "error_line", "exit_code"]

EXIT_FAILED, EXIT_USAGE, EXIT_NO_DEVICE = 1, 2, 3


def exit_code(exc: MaslamError) -> int:
    if isinstance(exc, UsageError | FileFormatError):
        return EXIT_USAGE
    code = getattr(exc, "exit_code", None)
    if isinstance(code, int):
        return code
    if isinstance(exc, DeviceError | LinkError):
        return EXIT_NO_DEVICE
    return EXIT_FAILED


def error_line(command: str, exc: MaslamError) -> str:
    """`maslam CMD: error: ...` for bad input, `maslam CMD: ...` for a failure; always a single line."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    prefix = "error: " if isinstance(exc, UsageError | FileFormatError) else ""
    return f"maslam {command}: {prefix}{text}"
