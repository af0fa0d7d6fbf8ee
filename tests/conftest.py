"""Shared test helpers: the read-only real-data fixtures in ../shared/fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("MOGEFLOW_FIXTURES", ROOT.parent / "shared" / "fixtures"))


def fixture_path(relative: str) -> Path:
    """Path of a file under ../shared/fixtures.

    Skips the test when the fixtures folder is absent (a checkout outside this workplace);
    fails when the folder is present but the file is missing, since that is a broken setup.
    """
    if not FIXTURES.is_dir():
        pytest.skip(f"real-data fixtures not found at {FIXTURES} (set MOGEFLOW_FIXTURES)")
    path = FIXTURES / relative
    if not path.exists():
        pytest.fail(f"fixture {relative} is missing from {FIXTURES}")
    return path


def pytest_configure(config):
    config.addinivalue_line("markers", "notebooks: runs the notebook chain (ordered last)")


def pytest_collection_modifyitems(session, config, items):
    """Unit tests first, then the notebook chain: `make test` reads in that order."""
    items.sort(key=lambda item: item.get_closest_marker("notebooks") is not None)
