"""Calibration fit, file format and refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from palpate.errors import CalibrationError
from palpate.probe.calibration import Calibration, fit_calibration
from palpate.probe.simulated import PalpModel, simulate_calibration_run


def test_recovers_positions_within_5um_rms_over_12mm(model: PalpModel) -> None:
    rng = np.random.default_rng(7)
    pos = np.linspace(0, 11.9e-3, 120)
    counts = simulate_calibration_run(model, pos, rng, samples_per_position=10_000)
    cal = fit_calibration(pos, counts)
    assert cal.degree == 6
    # Held-out check on a dense noise-free sweep of the whole range.
    x = np.linspace(0, 12e-3, 20_001)
    err = cal.linearize(model.unwrapped_counts(x)) - x
    assert np.sqrt(np.mean(err**2)) < 5e-6
    assert cal.residual_rms_m < 5e-6
    # And the uncalibrated map is far off, so the test can fail.
    nom = Calibration.nominal().linearize(model.unwrapped_counts(x)) - x
    assert np.sqrt(np.mean((nom - nom.mean()) ** 2)) > 20e-6


def test_save_load_round_trip(tmp_path: Path, calibration: Calibration) -> None:
    f = tmp_path / "cal.json"
    calibration.save(f)
    d = json.loads(f.read_text())
    assert d["format"] == "palpate.probe.calibration" and d["version"] == 1
    back = Calibration.load(f)
    assert back == calibration
    u = np.linspace(0, 30000, 101)
    np.testing.assert_array_equal(back.linearize(u), calibration.linearize(u))


def test_refuses_newer_version_and_other_files(tmp_path: Path, calibration: Calibration) -> None:
    d = calibration.to_dict()
    d["version"] = 2
    f = tmp_path / "v2.json"
    f.write_text(json.dumps(d))
    with pytest.raises(CalibrationError, match="version 2"):
        Calibration.load(f)
    f.write_text("{}")
    with pytest.raises(CalibrationError, match="not a palpate probe calibration"):
        Calibration.load(f)


def test_refuses_less_than_a_period(model: PalpModel) -> None:
    pos = np.linspace(0, 3e-3, 40)
    with pytest.raises(CalibrationError, match=r"span 3\.000 mm"):
        fit_calibration(pos, model.unwrapped_counts(pos))


def test_refuses_a_gap_in_the_period(model: PalpModel) -> None:
    pos = np.concatenate([np.linspace(0, 1e-3, 20), np.linspace(2.5e-3, 4.2e-3, 20)])
    with pytest.raises(CalibrationError, match="gap"):
        fit_calibration(pos, model.unwrapped_counts(pos))


def test_refuses_a_large_residual(model: PalpModel) -> None:
    pos = np.linspace(0, 8e-3, 80)
    counts = model.unwrapped_counts(pos) + np.random.default_rng(0).normal(0, 200, 80)
    with pytest.raises(CalibrationError, match="residual RMS"):
        fit_calibration(pos, counts)


def test_refuses_invalid_coefficients() -> None:
    with pytest.raises(CalibrationError, match="finite"):
        Calibration((0.0, float("nan")))
    with pytest.raises(CalibrationError, match="1..7"):
        Calibration(tuple([0.0] * 8))
