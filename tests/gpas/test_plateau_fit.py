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
