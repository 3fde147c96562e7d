"""Where the third-party test data lives: `<repo>/../shared/data` (read from there, never copied into the repo).

A git worktree sits a level deeper than a clone, so the ancestors are searched.
"""

from pathlib import Path


def shared_mtn() -> Path | None:
    for parent in Path(__file__).resolve().parents[1:]:
        candidate = parent / "shared" / "data" / "mtn"
        if candidate.is_dir():
            return candidate
    return None


MTN = shared_mtn()
