"""The drift-aware model: off without drift, on with it, and the offsets it recovers."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.errors import ConfigError, DataError
from palpate.gp.drift import DriftOptions, fit_drift, path_length
from palpate.probe.drift import ProbeDrift


def _raster(seed: int, drift: ProbeDrift) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """8 rows 3 mm apart, 30 mm long, a sample per mm, over a smooth 8 mm bump."""
    rng = np.random.default_rng(seed)
    pts, rows = [], []
    for r in range(8):
        u = np.arange(0, 30e-3, 1e-3)
        pts.append(np.column_stack([u if r % 2 == 0 else u[::-1], np.full(u.size, r * 3e-3)]))
        rows.append(np.full(u.size, r))
    P, R = np.concatenate(pts), np.concatenate(rows)
    d = np.hypot(P[:, 0] - 15e-3, P[:, 1] - 10.5e-3)
    y = 1.0 / (1.0 + np.exp((d - 5e-3) / 1e-3)) + rng.normal(0.0, 0.02, size=len(P))
    off = drift.offsets(R, path_length(P, R))
    return P, y + off, R, off


@pytest.mark.parametrize("seed", [0, 1])
def test_no_drift_keeps_the_plain_map(seed: int) -> None:
    P, y, R, _ = _raster(seed, ProbeDrift())
    fit = fit_drift(P, y, R)
    assert fit.model == "none"
    assert np.all(fit.baseline == 0)


def test_row_offsets_are_chosen_and_recovered() -> None:
    P, y, R, off = _raster(2, ProbeDrift("row", 0.4, seed=5))
    fit = fit_drift(P, y, R)
    assert fit.model in ("offset", "drift")
    true = np.array([off[R == r].mean() for r in range(8)])
    est = np.array([fit.baseline[R == r].mean() for r in range(8)])
    assert np.corrcoef(true, est)[0, 1] > 0.95
    assert np.ptp(est - true) < 0.35  # of offsets spread over 1.4
    assert fit.scores[fit.model] > fit.scores["none"] + 10


def test_turning_the_model_off_and_bad_settings() -> None:
    P, y, R, _ = _raster(0, ProbeDrift("row", 0.4, seed=5))
    assert fit_drift(P, y, R, options=DriftOptions(models=("none",))).model == "none"
    with pytest.raises(ConfigError, match="models"):
        DriftOptions(models=("sideways",))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="drift_lengthscale_min"):
        DriftOptions(drift_lengthscale_min=1.0)
    with pytest.raises(ConfigError, match="healthy_level"):
        DriftOptions(healthy_level=1.5)
    with pytest.raises(ConfigError, match="healthy_margin"):
        DriftOptions(healthy_margin=-1e-3)
    with pytest.raises(ConfigError, match="slope must be True, False or 'evidence'; got 'sometimes'"):
        DriftOptions(slope="sometimes")  # type: ignore[arg-type]
    with pytest.raises(DataError, match="one entry per sample"):
        fit_drift(P, y[:-1], R)
    with pytest.raises(ConfigError, match="ProbeDrift.kind"):
        ProbeDrift("sideways")  # type: ignore[arg-type]


@pytest.mark.long
def test_row_offsets_on_the_rows_that_cross_the_inclusion_are_not_pulled_by_it() -> None:
    """The baseline is anchored on healthy tissue (2 mm clear of the bump's edge along a
    row): the rows over the bump get their offset nearly as exactly as the others
    (fitted on every bin, those rows take up part of the bump's flat top)."""
    P, y, R, off = _raster(3, ProbeDrift("row", 0.4, seed=7))
    fit = fit_drift(P, y, R, options=DriftOptions(healthy_margin=2e-3))
    anchored = fit.baseline - off
    loose = fit_drift(P, y, R, options=DriftOptions(healthy_passes=0)).baseline - off
    err = [np.ptp([b[R == r].mean() for r in range(8)]) for b in (anchored, loose)]
    assert err[0] < 0.1  # of offsets spread over 1.6 and a bump of 1
    assert err[0] < 0.6 * err[1]



@pytest.mark.long
def test_a_straight_line_per_row_follows_ramps_across_the_inclusion() -> None:
    P, y, R, off = _raster(2, ProbeDrift("ramp", 0.4, seed=2))
    rms = []
    for slope in (False, True, "evidence"):
        fit = fit_drift(P, y, R, options=DriftOptions(slope=slope))
        assert fit.model == "drift"
        assert fit.slope is (slope is not False)
        res = fit.baseline - off
        rms.append(float(np.sqrt(np.mean((res - res.mean()) ** 2))))
    assert rms[1] < 0.85 * rms[0]
    assert fit.slope_gain is not None and fit.slope_gain > 0  # the ramps pay for the line by evidence
    assert rms[2] < 0.85 * rms[0]


def test_the_line_per_row_is_not_kept_without_ramps() -> None:
    P, y, R, _ = _raster(1, ProbeDrift("row", 0.4, seed=3))
    fit = fit_drift(P, y, R, options=DriftOptions(models=("none", "drift")))
    assert fit.model == "drift"
    assert fit.slope is False and fit.slope_gain is not None and fit.slope_gain < 0
