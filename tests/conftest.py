"""Shared fixtures: the thesis workspace and shapes, and the shared recorded data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from palpate.geometry import Workspace, thesis_disk, thesis_horseshoe, thesis_workspace

# The reliability summary (RELIABILITY.md c): the ``reliability`` fixture, the ``hazard``
# marker and reliability-summary.json.
pytest_plugins = ["tests.reliability.plugin"]

REPO = Path(__file__).resolve().parents[1]

#: kill -9 trials of tests/session/test_crash.py (RELIABILITY L1 asks for >= 200).
KILL9_TRIALS = 200


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--kill9-trials",
        type=int,
        default=int(os.environ.get("PALPATE_KILL9_TRIALS", KILL9_TRIALS)),
        help=f"kill -9 trials of the crash test (default $PALPATE_KILL9_TRIALS or {KILL9_TRIALS})",
    )


def shared_data_dir() -> Path:
    """``../shared/data`` beside the repository (or $PALPATE_SHARED_DATA)."""
    env = os.environ.get("PALPATE_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


@pytest.fixture
def recordings() -> Path:
    d = shared_data_dir() / "dvrk-recordings"
    if not d.is_dir():
        pytest.skip(f"recorded dVRK data not found at {d} (set PALPATE_SHARED_DATA)")
    return d


@pytest.fixture(scope="session")
def workspace() -> Workspace:
    return thesis_workspace()


@pytest.fixture(scope="session")
def small_workspace() -> Workspace:
    return thesis_workspace(nx=60, ny=40)


@pytest.fixture(scope="session")
def disk(workspace):
    return thesis_disk(workspace)


@pytest.fixture(scope="session")
def horseshoe(workspace):
    return thesis_horseshoe(workspace)
