"""The plateau fit's analytic Jacobian against finite differences, and the fit it gives."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.special import expit

from palpate.gpas.plateau import fit_plateaus


def _samples(seed: int, n: int = 60) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = rng.uniform(-6e-3, 6e-3, n)
    y = 0.2 + 0.7 * expit(1400.0 * (d - 3e-4)) + rng.normal(0, 0.03, n)
    return d, y


@pytest.mark.parametrize("seed", range(4))
def test_fit_equals_a_finite_difference_fit(seed: int) -> None:
    d, y = _samples(seed)
    fit = fit_plateaus(d, y)
    spread = float(np.ptp(y))

    def resid(t: np.ndarray) -> np.ndarray:
        return (t[0] + (t[1] - t[0]) * expit(np.exp(t[2]) * (d - t[3])) - y) / spread

    # the same two-stage fit with scipy's finite-difference Jacobian
    x0 = np.array([np.median(y[d < 0]), np.median(y[d > 0]), np.log(1.0 / np.median(np.abs(d))), 0.0])
    dlim = float(np.abs(d).max())
    lb, ub = [-np.inf, -np.inf, np.log(100.0), -dlim], [np.inf, np.inf, np.log(5.0e4), dlim]
    xs = np.array([spread, spread, 1.0, float(np.median(np.abs(d)))])
    first = least_squares(resid, x0, bounds=(lb, ub), x_scale=xs)
    r = resid(first.x)
    f_scale = max(1.5 * float(np.median(np.abs(r - np.median(r)))) * 1.4826, 1e-6)
    ref = least_squares(resid, first.x, bounds=(lb, ub), loss="soft_l1", f_scale=f_scale, x_scale=xs)
    assert fit.level == pytest.approx(0.5 * (ref.x[0] + ref.x[1]), abs=1e-6 * spread)
    assert fit.low == pytest.approx(ref.x[0], abs=1e-5 * spread)
    assert fit.high == pytest.approx(ref.x[1], abs=1e-5 * spread)
    assert abs(fit.level - 0.55) < 0.05


def test_analytic_jacobian_matches_finite_differences() -> None:
    from scipy.optimize._numdiff import approx_derivative

    d, y = _samples(7)
    spread = float(np.ptp(y))
    t = np.array([0.21, 0.88, np.log(1300.0), 2e-4])

    def resid(t: np.ndarray) -> np.ndarray:
        return (t[0] + (t[1] - t[0]) * expit(np.exp(t[2]) * (d - t[3])) - y) / spread

    k = np.exp(t[2])
    s = expit(k * (d - t[3]))
    g = (t[1] - t[0]) * s * (1 - s)
    J = np.column_stack([1 - s, s, g * k * (d - t[3]), -g * k]) / spread
    assert np.allclose(J, approx_derivative(resid, t, method="3-point"), rtol=1e-5, atol=1e-6)


def _soft_l1_cost(fit: object, d: np.ndarray, y: np.ndarray, f_scale: float) -> float:
    r = (fit.predict(d) - y) / float(np.ptp(y))  # type: ignore[attr-defined]
    return float(np.sum(f_scale**2 * (np.sqrt(1.0 + (r / f_scale) ** 2) - 1.0)))


@pytest.mark.parametrize("seed", range(12))
def test_the_levenberg_marquardt_fit_ends_where_scipy_does_or_lower(seed: int) -> None:
    # the default solver against scipy's least_squares on the same two-stage robust fit:
    # outliers, steep and shallow edges, few and many samples
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(12, 120))
    k = float(rng.choice([300.0, 1400.0, 8000.0, 4.0e4]))
    d = rng.uniform(-6e-3, 6e-3, n)
    y = 0.2 + 0.7 * expit(k * (d - 3e-4)) + rng.normal(0, 0.03, n)
    y[rng.choice(n, max(1, n // 15), replace=False)] += rng.normal(0, 0.3, max(1, n // 15))
    lm = fit_plateaus(d, y)
    ref = fit_plateaus(d, y, solver="scipy")
    spread = float(np.ptp(y))
    assert lm.level == pytest.approx(ref.level, abs=1e-5 * spread)
    assert lm.low == pytest.approx(ref.low, abs=1e-4 * spread)
    assert lm.high == pytest.approx(ref.high, abs=1e-4 * spread)
    assert lm.level_std == pytest.approx(ref.level_std, rel=1e-3, abs=1e-6 * spread)
    assert lm.residual_std == pytest.approx(ref.residual_std, rel=1e-3, abs=1e-6 * spread)
    # the same robust cost (scipy's f_scale from its own first fit), no higher than scipy's
    f_scale = max(1.5 * ref.residual_std / spread, 1e-6)
    assert _soft_l1_cost(lm, d, y, f_scale) <= _soft_l1_cost(ref, d, y, f_scale) * (1 + 1e-6)


def test_the_levenberg_marquardt_fit_keeps_its_bounds() -> None:
    # a step sharper than the upper slope bound: the slope ends on the bound, as scipy's
    d = np.linspace(-5e-3, 5e-3, 41)
    y = np.where(d > 1e-4, 0.9, 0.2) + np.random.default_rng(3).normal(0, 0.01, len(d))
    lm = fit_plateaus(d, y, slope_bounds=(100.0, 2000.0))
    ref = fit_plateaus(d, y, slope_bounds=(100.0, 2000.0), solver="scipy")
    assert lm.slope <= 2000.0 * (1 + 1e-12)
    assert lm.slope == pytest.approx(ref.slope, rel=1e-4)
    assert lm.level == pytest.approx(ref.level, abs=1e-6)
    with pytest.raises(Exception, match="solver"):
        fit_plateaus(d, y, solver="newton")
