"""Fixtures every test box may use (the plain helpers are in helpers.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from helpers import MTN, REPO


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def mtn_dir() -> Path:
    """The public RoboPlus motion files in ../shared/data/mtn; the test is skipped where they are absent."""
    if MTN is None:
        pytest.skip("third-party motion files (../shared/data/mtn) not present")
    return MTN


@pytest.fixture(scope="session")
def motion_set():
    """The project's own motion set, loaded once."""
    from firmware_emu.motion.project_format import load_project
    from motions import default_motion_path

    motion_set, _warnings = load_project(default_motion_path())
    return motion_set
