"""Properties of the exact GP and a cross-check against scikit-learn."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpate.errors import ConfigError, DataError, NumericalFailure
from palpate.gp import GaussianProcess, GPHyperparameters

sk_gp = pytest.importorskip("sklearn.gaussian_process")
sk_k = pytest.importorskip("sklearn.gaussian_process.kernels")


def _data(n=40, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(0, 0.02, (n, 2))
    y = np.sin(X[:, 0] * 300) + np.cos(X[:, 1] * 200) + rng.normal(0, 0.05, n)
    grid = rng.uniform(0, 0.02, (700, 2))
    return X, y, grid


def _sklearn_kernel(name, ls, s2):
    if name == "se":
        return sk_k.ConstantKernel(s2, "fixed") * sk_k.RBF(ls, "fixed")
    nu = {"matern12": 0.5, "matern32": 1.5, "matern52": 2.5}[name]
    return sk_k.ConstantKernel(s2, "fixed") * sk_k.Matern(ls, "fixed", nu=nu)


@pytest.mark.parametrize("kernel", ["se", "matern12", "matern32", "matern52"])
def test_matches_scikit_learn(kernel):
    X, y, grid = _data()
    hp = GPHyperparameters(lengthscale=3e-3, signal_std=0.8, noise_std=0.1, kernel=kernel)
    gp = GaussianProcess(hp, grid=grid, mean="zero", scale="absolute")
    gp.add(X[:7], y[:7])
    gp.add(X[7:], y[7:])  # incremental, in two blocks
    ref = sk_gp.GaussianProcessRegressor(_sklearn_kernel(kernel, 3e-3, 0.64), alpha=0.01, optimizer=None).fit(X, y)
    m, s = ref.predict(grid, return_std=True)
    assert np.allclose(gp.grid_mean, m, rtol=1e-6, atol=1e-9 * np.abs(m).max())
    assert np.allclose(gp.grid_std, s, rtol=1e-6)
    mu, sd = gp.predict(grid, chunk=100)
    assert np.allclose(mu, m, rtol=1e-6, atol=1e-9) and np.allclose(sd, s, rtol=1e-6)


def test_constant_mean_is_the_gls_estimate():
    X, y, grid = _data()
    y = y + 7.0
    hp = GPHyperparameters(lengthscale=3e-3, signal_std=0.8, noise_std=0.1, kernel="se")
    gp = GaussianProcess(hp, grid=grid, mean="constant", scale="absolute").add(X, y)
    K = hp.make_kernel()(X, X) * 0.64 + 0.01 * np.eye(len(X))
    Ki = np.linalg.inv(K)
    one = np.ones(len(X))
    beta = one @ Ki @ y / (one @ Ki @ one)
    assert gp.beta()[0] == pytest.approx(beta, rel=1e-8)
    ks = hp.make_kernel()(grid, X) * 0.64
    assert np.allclose(gp.grid_mean, beta + ks @ Ki @ (y - beta), rtol=1e-8)


def test_interpolates_training_points_with_small_noise():
    X, y, _ = _data(25)
    gp = GaussianProcess(GPHyperparameters(lengthscale=4e-3, signal_std=1.0, noise_std=1e-4), grid=X, mean="constant", scale="absolute")
    gp.add(X, y)
    assert np.allclose(gp.grid_mean, y, atol=1e-3)
    assert gp.grid_std.max() < 1e-3


@pytest.mark.hazard("G1")
def test_variance_never_negative_and_shrinks_where_sampled():
    X, y, grid = _data()
    gp = GaussianProcess(GPHyperparameters(), grid=grid)
    before = gp.grid_variance / gp.signal_variance
    for i in range(len(X)):
        gp.add(X[i : i + 1], y[i : i + 1])
        after = gp.grid_variance / gp.signal_variance
        assert after.min() >= 0
        assert np.all(after <= before + 1e-12)
        before = after


def test_variance_only_update_equals_a_full_refit():
    X, y, grid = _data()
    hp = GPHyperparameters(noise_std=0.05)
    gp = GaussianProcess(hp, grid=grid).add(X[:20], y[:20])
    mean_before = gp.grid_mean.copy()
    f = gp.fantasy()
    for x in X[20:30]:
        f.add(x)
    ref = GaussianProcess(hp, grid=grid).add(X[:30], y[:30])
    # Variances in units of the signal variance (the scale depends on the y values told).
    assert np.allclose(f.variance / gp.signal_variance, ref.grid_variance / ref.signal_variance, atol=1e-12)
    assert np.array_equal(gp.grid_mean, mean_before)  # the fantasy leaves the mean untouched


def test_told_fantasy_reuses_rows_and_equals_block_update():
    X, y, grid = _data()
    hp = GPHyperparameters(noise_std=0.05)
    gp = GaussianProcess(hp, grid=grid, mean="constant").add(X[:20], y[:20])
    f = gp.fantasy()
    for x in X[20:30]:
        f.add(x)
    perm = np.random.default_rng(0).permutation(10)
    gp.add(X[20:30][perm], y[20:30][perm], fantasy=f)  # told in tour order
    ref = GaussianProcess(hp, grid=grid, mean="constant").add(X[:30], y[:30])
    assert np.allclose(gp.grid_mean, ref.grid_mean, atol=1e-10)
    assert np.allclose(gp.grid_variance, ref.grid_variance, atol=1e-12)


def test_stale_fantasy_is_refused():
    X, y, grid = _data()
    gp = GaussianProcess(grid=grid).add(X[:5], y[:5])
    f = gp.fantasy()
    gp.add(X[5:6], y[5:6])
    with pytest.raises(DataError, match="stale"):
        f.add(X[7])


@pytest.mark.hazard("G1")
def test_duplicates_and_near_duplicates_are_safe():
    """G1: duplicate inputs with different y fit through the noise floor or jitter."""
    rng = np.random.default_rng(2)
    base = rng.uniform(0, 0.01, (30, 2))
    X = np.vstack([base, base, base + 1e-9])
    y = rng.normal(size=len(X))
    for noise in (0.0, 1e-6, 0.05):
        gp = GaussianProcess(GPHyperparameters(noise_std=noise), grid=base).add(X, y)
        assert np.all(np.isfinite(gp.grid_mean)) and gp.grid_variance.min() >= 0
        assert gp.jitter_used >= 1e-8
    # A fantasy at an already measured location is fine too.
    f = gp.fantasy()
    f.add(X[0])
    assert np.all(np.isfinite(f.variance)) and f.variance.min() >= 0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.hazard("G3")
def test_non_finite_data_is_rejected_and_nothing_changes(bad):
    """G3, Inf included."""
    X, y, grid = _data()
    gp = GaussianProcess(grid=grid).add(X[:10], y[:10])
    mean_before = gp.grid_mean.copy()
    yb = y[10:15].copy()
    yb[2] = bad
    with pytest.raises(DataError, match=r"y\[2\]"):
        gp.add(X[10:15], yb)
    Xb = X[10:15].copy()
    Xb[1, 0] = bad
    with pytest.raises(DataError):
        gp.add(Xb, y[10:15])
    assert gp.n == 10 and np.array_equal(gp.grid_mean, mean_before)


@pytest.mark.hazard("G6")
def test_memory_budget_is_refused_before_allocating():
    """G6: an (N x n) matrix over the budget raises before it is allocated."""
    grid = np.random.default_rng(0).uniform(0, 0.01, (10000, 2))
    gp = GaussianProcess(grid=grid, memory_budget=10000 * 50 * 8)
    X = np.random.default_rng(1).uniform(0, 0.01, (60, 2))
    gp.add(X[:40], np.zeros(40))
    with pytest.raises(NumericalFailure, match="memory budget"):
        gp.add(X[40:], np.zeros(20))
    assert gp.n == 40


@pytest.mark.hazard("G4")
def test_extreme_lengthscales_stay_finite():
    """G4: lengthscale towards infinity (rank-1 K) and towards zero."""
    X, y, grid = _data()
    for ls in (1e3 - 1, 1e-7):
        gp = GaussianProcess(GPHyperparameters(lengthscale=ls, noise_std=1e-3), grid=grid).add(X, y)
        assert np.all(np.isfinite(gp.grid_mean)) and gp.grid_variance.min() >= 0


@pytest.mark.hazard("G4")
def test_fitting_raises_the_marginal_likelihood():
    X, y, grid = _data(60)
    gp = GaussianProcess(GPHyperparameters(lengthscale=1e-2, signal_std=0.2, noise_std=0.3), grid=grid, mean="constant").add(X, y)
    before = gp.log_marginal_likelihood()
    hp = gp.fit_hyperparameters(rng=0, restarts=2)
    assert gp.log_marginal_likelihood() > before
    assert 5e-4 <= float(np.mean(hp.lengthscale)) <= 2e-2  # inside the documented bounds


def test_linear_mean_recovers_a_trend():
    rng = np.random.default_rng(4)
    grid = rng.uniform(0, 0.02, (300, 2))
    X = rng.uniform(0, 0.02, (80, 2))
    y = 2.0 + 50.0 * X[:, 0] + rng.normal(0, 0.01, 80)
    gp = GaussianProcess(GPHyperparameters(lengthscale=2e-3, noise_std=0.01), grid=grid, mean="linear").add(X, y)
    assert np.allclose(gp.grid_trend(), 2.0 + 50.0 * grid[:, 0], atol=0.02)


def test_hyperparameter_validation():
    with pytest.raises(ConfigError):
        GPHyperparameters(lengthscale=-1.0)
    with pytest.raises(ConfigError):
        GPHyperparameters(kernel="rbf")
    with pytest.raises(ConfigError):
        GPHyperparameters(noise_std=float("nan"))
    with pytest.raises(ConfigError):
        GaussianProcess(mean="quadratic")  # type: ignore[arg-type]


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 30), st.integers(0, 10_000))
def test_incremental_equals_batch_for_any_split(split, seed):
    X, y, grid = _data(31, seed)
    hp = GPHyperparameters(noise_std=0.02)
    a = GaussianProcess(hp, grid=grid, mean="constant").add(X[:split], y[:split]).add(X[split:], y[split:])
    b = GaussianProcess(hp, grid=grid, mean="constant").add(X, y)
    assert np.allclose(a.grid_mean, b.grid_mean, atol=1e-8)
    assert np.allclose(a.grid_variance, b.grid_variance, atol=1e-10)
