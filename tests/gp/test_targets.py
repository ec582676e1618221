"""Replacing a GP's targets in place (``set_targets``) equals telling it the new values."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.errors import DataError
from palpate.geometry import Workspace
from palpate.gp import GaussianProcess, GPHyperparameters, LocalGP, LocalGPOptions
from palpate.paths import sample_path

WS = Workspace(0.02, 0.015, nx=40, ny=30)
HYPER = GPHyperparameters(lengthscale=2.5e-3, noise_std=0.05)


def _path(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    path = sample_path(rng.uniform(0, [0.02, 0.015], (12, 2)), 4e-4)
    y = np.tanh((path[:, 0] - 0.01) * 600) + 0.02 * rng.normal(size=len(path))
    y2 = y + 0.3 * np.sin(path[:, 1] * 300) + 0.1  # other targets at the same points
    return path, y, y2


@pytest.mark.parametrize("mean", ["zero", "constant", "linear"])
@pytest.mark.parametrize("rows", ["float64", "float32"])
def test_exact_gp_with_replaced_targets_equals_one_told_them(mean: str, rows: str) -> None:
    X, y, y2 = _path(1)
    gp = GaussianProcess(HYPER, grid=WS.grid, mean=mean, bounds=WS.bounds, rows_dtype=rows)  # type: ignore[arg-type]
    for i in range(0, len(X), 50):
        gp.add(X[i : i + 50], y[i : i + 50])
    before = gp.grid_mean
    v0 = gp.version
    gp.set_targets(y2)
    ref = GaussianProcess(HYPER, grid=WS.grid, mean=mean, bounds=WS.bounds).add(X, y2)  # type: ignore[arg-type]
    tol = 1e-8 if rows == "float64" else 1e-5
    assert gp.version > v0
    assert np.max(np.abs(gp.grid_mean - ref.grid_mean)) < tol
    assert np.max(np.abs(gp.grid_mean - before)) > 0.1  # the map did change
    assert np.allclose(gp.grid_variance, ref.grid_variance, rtol=1e-6 if rows == "float64" else 1e-4, atol=1e-12)
    m, s = gp.predict(X[:7])
    m2, s2 = ref.predict(X[:7])
    assert np.allclose(m, m2, atol=tol) and np.allclose(s, s2, atol=1e-6)
    assert gp.log_marginal_likelihood() == pytest.approx(ref.log_marginal_likelihood(), rel=1e-8)


@pytest.mark.parametrize("opts", [LocalGPOptions(cell=0), LocalGPOptions(cell=5e-4), LocalGPOptions(cell=5e-4, compact_ratio=1.0)])
def test_local_gp_with_replaced_targets_equals_one_told_them_in_the_same_calls(opts: LocalGPOptions) -> None:
    X, y, y2 = _path(2)
    a = LocalGP(HYPER, grid=WS.grid, bounds=WS.bounds, options=opts, mean="baseline")
    b = LocalGP(HYPER, grid=WS.grid, bounds=WS.bounds, options=opts, mean="baseline")
    for i in range(0, len(X), 37):
        a.add(X[i : i + 37], y[i : i + 37])
        b.add(X[i : i + 37], y2[i : i + 37])
    a.grid_variance  # grid rows built before the replacement are kept  # noqa: B018
    a.set_targets(y2)
    assert np.max(np.abs(a.grid_mean - b.grid_mean)) < 1e-9
    assert np.allclose(a.grid_variance, b.grid_variance, rtol=1e-9, atol=1e-14)
    assert np.array_equal(a.y, y2)
    # told again afterwards, both still agree
    a.add(X[:20], y2[:20])
    b.add(X[:20], y2[:20])
    assert np.max(np.abs(a.grid_mean - b.grid_mean)) < 1e-9


def test_bad_targets_change_nothing() -> None:
    X, y, _ = _path(3)
    for gp in (GaussianProcess(HYPER, grid=WS.grid, bounds=WS.bounds), LocalGP(HYPER, grid=WS.grid, bounds=WS.bounds)):
        gp.add(X, y)
        mu = gp.grid_mean.copy()
        with pytest.raises(DataError, match="one value per told"):
            gp.set_targets(y[:-1])
        bad = y.copy()
        bad[5] = np.nan
        with pytest.raises(DataError, match="finite"):
            gp.set_targets(bad)
        assert np.array_equal(gp.grid_mean, mu) and np.array_equal(gp.y, y)
