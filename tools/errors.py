"""Errors every subcommand shares (kept apart from `tools.cli` so `python -m tools.cli` sees the same classes)."""


class UsageError(Exception):
    """A bad command-line value or input file; reported as `maslam CMD: error: ...` with exit code 2."""
