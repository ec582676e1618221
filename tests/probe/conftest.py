"""Shared fixtures of the probe tests."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from palpate.probe.calibration import Calibration
from palpate.probe.simulated import PalpModel, reference_calibration


def dvrk_dir() -> Path:
    """The shared dVRK recordings (``../shared/data/dvrk-recordings`` or $PALPATE_DATA)."""
    env = os.environ.get("PALPATE_DATA")
    root = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data"
    return root / "dvrk-recordings"


@pytest.fixture(scope="session")
def dvrk_sweeps() -> tuple[Path, Path]:
    d = dvrk_dir()
    a, b = d / "sweep_L2R.csv", d / "sweep_R2L.csv"
    if not (a.exists() and b.exists()):
        pytest.skip(f"dVRK recordings not found under {d} (set PALPATE_DATA)")
    return a, b


@pytest.fixture(scope="session")
def model() -> PalpModel:
    return PalpModel()


@pytest.fixture(scope="session")
def calibration(model: PalpModel) -> Calibration:
    return reference_calibration(model)
