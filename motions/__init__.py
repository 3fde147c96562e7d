"""The project's own motion set (data written by `motions/generate.py`)."""

from __future__ import annotations

from pathlib import Path


def default_motion_path() -> Path:
    """Where the project's humanoid motion set lives (installed as package data)."""
    return Path(__file__).resolve().with_name("humanoid.json")
