"""The exact GP's fast paths against its reference paths and scikit-learn.

Each fast path (kernel rows on a lattice, the table of lattice offsets, the kept
factorisation of a kernel switch, float32 grid rows) is checked against the plain
computation it replaces: bitwise where it claims to be, within a stated tolerance where
it rounds differently.
"""

from __future__ import annotations

import numpy as np
import pytest

from palpate.errors import ConfigError
from palpate.geometry import Workspace
from palpate.gp import GaussianProcess, GPHyperparameters
from palpate.gp.kernels import KERNELS, lattice_axes, make_kernel, on_lattice

sk_gp = pytest.importorskip("sklearn.gaussian_process")
sk_k = pytest.importorskip("sklearn.gaussian_process.kernels")

WS = Workspace(origin=(0.0, 0.0), width=0.03, height=0.02, nx=60, ny=40)


def _data(n: int = 45, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(WS.grid), n, replace=False)
    X = np.array(WS.grid[idx])
    y = np.sin(X[:, 0] * 300) + np.cos(X[:, 1] * 200) + rng.normal(0, 0.05, n)
    return X, y


def test_lattice_axes_recognise_only_a_row_major_lattice() -> None:
    axes = lattice_axes(np.asarray(WS.grid))
    assert axes is not None and len(axes[0]) == WS.nx and len(axes[1]) == WS.ny
    shuffled = np.asarray(WS.grid)[np.random.default_rng(0).permutation(len(WS.grid))]
    assert lattice_axes(shuffled) is None
    assert lattice_axes(np.random.default_rng(1).uniform(0, 1, (100, 2))) is None


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("lengthscale", [2.5e-3, (2e-3, 4e-3)])
def test_lattice_rows_are_bitwise_the_kernel(kernel: str, lengthscale: float | tuple[float, float]) -> None:
    k = make_kernel(kernel, lengthscale)
    xs, ys = WS.axes
    A = np.random.default_rng(2).uniform(0, 0.03, (7, 2))
    assert np.array_equal(on_lattice(k, A, xs, ys), k(A, np.asarray(WS.grid)))
    # a block of whole lattice rows
    assert np.array_equal(on_lattice(k, A, xs, ys[5:17]), k(A, np.asarray(WS.grid)[5 * WS.nx : 17 * WS.nx]))


@pytest.mark.parametrize("kernel", ["se", "matern32", "matern52"])
def test_offset_table_rows_match_the_kernel_to_rounding(kernel: str) -> None:
    gp = GaussianProcess(GPHyperparameters(kernel=kernel), grid=WS.grid, bounds=WS.bounds)
    X, _ = _data(12)
    off = X + 1e-5  # not lattice points: the per-axis path
    g = np.asarray(WS.grid)
    assert np.abs(gp._grid_kernel(X) - gp.kernel(X, g)).max() < 1e-14
    assert np.array_equal(gp._grid_kernel(off), gp.kernel(off, g))
    idx = np.random.default_rng(3).choice(len(g), 300, replace=False)
    assert np.abs(gp._subset_kernel(X[0], g[idx], idx) - gp.kernel(X[:1], g[idx])[0]).max() < 1e-14


@pytest.mark.parametrize("kernel", ["se", "matern32"])
def test_lattice_gp_matches_scikit_learn_and_the_plain_grid(kernel: str) -> None:
    X, y = _data()
    hp = GPHyperparameters(lengthscale=3e-3, signal_std=0.8, noise_std=0.1, kernel=kernel)
    gp = GaussianProcess(hp, grid=WS.grid, mean="zero", scale="absolute")
    assert gp._lattice is not None
    gp.add(X[:9], y[:9])
    fant = gp.fantasy()
    for p in X[9:19]:
        fant.add(p)
    gp.add(X[9:19], y[9:19], fantasy=fant)  # the fantasy's rows, reused
    gp.add(X[19:], y[19:])
    # the same grid, shuffled: no lattice, the plain kernel
    perm = np.random.default_rng(4).permutation(len(WS.grid))
    plain = GaussianProcess(hp, grid=np.asarray(WS.grid)[perm], mean="zero", scale="absolute").fit(X, y)
    assert plain._lattice is None
    assert np.abs(gp.grid_mean[perm] - plain.grid_mean).max() < 1e-11
    assert np.abs(gp.grid_variance[perm] - plain.grid_variance).max() < 1e-11
    s2 = 0.64
    kern = (sk_k.ConstantKernel(s2, "fixed") * (sk_k.RBF(3e-3, "fixed") if kernel == "se"
                                                  else sk_k.Matern(3e-3, "fixed", nu=1.5)))
    ref = sk_gp.GaussianProcessRegressor(kern, alpha=0.01, optimizer=None).fit(X, y)
    m, s = ref.predict(np.asarray(WS.grid), return_std=True)
    assert np.allclose(gp.grid_mean, m, rtol=1e-6, atol=1e-9 * np.abs(m).max())
    assert np.allclose(gp.grid_std, s, rtol=1e-6, atol=1e-9)


def test_kernel_switch_back_extends_the_kept_factorisation() -> None:
    X, y = _data(60)
    h1 = GPHyperparameters(kernel="se", lengthscale=3.5e-3)
    h2 = GPHyperparameters(kernel="matern52", lengthscale=3.5e-3)
    gp = GaussianProcess(h1, grid=WS.grid, bounds=WS.bounds)
    gp.add(X[:20], y[:20])
    gp.set_hyperparameters(h2)
    gp.add(X[20:40], y[20:40])
    gp.set_hyperparameters(h1)  # back to se: extends the kept se factor by 20 points
    assert h2 in gp._stash
    gp.add(X[40:], y[40:])
    v = gp.version
    gp.set_hyperparameters(h2)
    assert gp.version > v
    for h in (h2, h1):
        gp.set_hyperparameters(h)
        ref = GaussianProcess(h, grid=WS.grid, bounds=WS.bounds).fit(X, y)
        assert gp.n == 60
        assert np.abs(gp.grid_mean - ref.grid_mean).max() < 1e-10
        assert np.abs(gp.grid_variance - ref.grid_variance).max() < 1e-10
        assert gp.log_marginal_likelihood() == pytest.approx(ref.log_marginal_likelihood(), rel=1e-12)


def test_a_kept_factorisation_of_other_data_is_not_reused() -> None:
    X, y = _data(30)
    h1, h2 = GPHyperparameters(kernel="se"), GPHyperparameters(kernel="matern32")
    gp = GaussianProcess(h1, grid=WS.grid, bounds=WS.bounds).fit(X[:10], y[:10])
    gp.set_hyperparameters(h2)
    gp.fit(X[10:], y[10:])  # forgets everything, the kept factor included
    gp.set_hyperparameters(h1)
    ref = GaussianProcess(h1, grid=WS.grid, bounds=WS.bounds).fit(X[10:], y[10:])
    assert np.abs(gp.grid_mean - ref.grid_mean).max() < 1e-10


def test_float32_rows_stay_within_their_rounding_of_the_float64_reference() -> None:
    X, y = _data(80)
    hp = GPHyperparameters(kernel="matern32")
    a = GaussianProcess(hp, grid=WS.grid, bounds=WS.bounds)
    b = GaussianProcess(hp, grid=WS.grid, bounds=WS.bounds, rows_dtype="float32")
    for lo in range(0, 80, 10):
        a.add(X[lo : lo + 10], y[lo : lo + 10])
        b.add(X[lo : lo + 10], y[lo : lo + 10])
    assert b._V is not None and b._V.dtype == np.float32
    rng = float(np.ptp(y))
    assert np.abs(a.grid_mean - b.grid_mean).max() < 1e-5 * rng
    assert np.abs(a.grid_std - b.grid_std).max() < 1e-5 * rng
    fa, fb = a.fantasy(), b.fantasy()
    for p in np.asarray(WS.grid)[[5, 500, 1500]]:
        fa.add(p)
        fb.add(p)
    assert np.abs(fa.variance - fb.variance).max() < 1e-5 * rng**2
    with pytest.raises(ConfigError, match="rows_dtype"):
        GaussianProcess(hp, grid=WS.grid, rows_dtype="float16")  # type: ignore[arg-type]


@pytest.mark.parametrize("kernel", ["se", "matern32"])
def test_float32_rows_updated_in_float32_stay_near_the_float64_rows(kernel: str) -> None:
    # the in-place float32 update (sgemm, strsm on the stored rows) against the float64
    # in-place rows, and its running sums against the float64 posterior
    X, y = _data(90, seed=8)
    hp = GPHyperparameters(kernel=kernel)
    a = GaussianProcess(hp, grid=WS.grid, bounds=WS.bounds)
    b = GaussianProcess(hp, grid=WS.grid, bounds=WS.bounds, rows_dtype="float32")
    taken = []
    inner = b._add_block_in_place
    b._add_block_in_place = lambda *args: taken.append(inner(*args)) or taken[-1]  # type: ignore[method-assign]
    for lo in range(0, 90, 10):
        a.add(X[lo : lo + 10], y[lo : lo + 10])
        b.add(X[lo : lo + 10], y[lo : lo + 10])
    assert taken and all(taken)  # every block took the float32 in-place path
    assert a._V is not None and b._V is not None and b._V.dtype == np.float32
    assert np.abs(a._V[:90] - b._V[:90]).max() < 2e-5
    rng = float(np.ptp(y))
    assert np.abs(a.grid_mean - b.grid_mean).max() < 2e-5 * rng
    assert np.abs(a.grid_variance - b.grid_variance).max() < 2e-5 * rng**2
    # a fantasy's candidate rows read from the float32 columns
    fa, fb = a.fantasy(subset=np.arange(0, 2400, 3)), b.fantasy(subset=np.arange(0, 2400, 3))
    for j in (4, 40, 400):
        fa.add_candidate(j)
        fb.add_candidate(j)
    assert np.abs(fa.variance - fb.variance).max() < 2e-5 * rng**2


@pytest.mark.parametrize("kernel", ["se", "matern32"])
def test_block_rows_written_in_place_equal_the_chunked_rows(kernel: str) -> None:
    # the in-place dgemm/dtrsm update of a told block against the chunked reference path
    X, y = _data(60, seed=5)
    hp = GPHyperparameters(kernel=kernel)
    fast = GaussianProcess(hp, grid=WS.grid, bounds=WS.bounds)
    ref = GaussianProcess(hp, grid=WS.grid, bounds=WS.bounds)
    ref._add_block_in_place = lambda *args: False  # type: ignore[method-assign]
    for lo, hi in ((0, 5), (5, 15), (15, 35), (35, 60)):
        fast.add(X[lo:hi], y[lo:hi])
        ref.add(X[lo:hi], y[lo:hi])
    assert fast._V is not None and ref._V is not None
    assert np.abs(fast._V[:60] - ref._V[:60]).max() < 1e-13
    assert np.abs(fast.grid_mean - ref.grid_mean).max() < 1e-12 * float(np.ptp(y))
    assert np.abs(fast.grid_variance - ref.grid_variance).max() < 1e-12 * float(np.ptp(y)) ** 2
    # the offset-table slices are the table's values, mirrored
    T, T2 = fast._offsets(), fast._offsets2()
    dy, dx = np.abs(np.arange(1 - WS.ny, WS.ny)), np.abs(np.arange(1 - WS.nx, WS.nx))
    assert np.array_equal(T2, T[dy][:, dx])


@pytest.mark.parametrize("subset", [False, True])
def test_candidate_rows_of_a_fantasy_equal_the_solved_rows_and_the_posterior(subset: bool) -> None:
    # a grid candidate's factor row read from the grid rows, against the triangular solve
    # of the reference path, and the fantasy's variance against the GP told those points
    X, y = _data(30, seed=6)
    gp = GaussianProcess(GPHyperparameters(), grid=WS.grid, bounds=WS.bounds).fit(X, y)
    g = np.asarray(WS.grid)
    rng = np.random.default_rng(7)
    idx = np.sort(rng.choice(len(g), 500, replace=False)) if subset else None
    pos = rng.choice(500, 8, replace=False)
    pick = (idx if idx is not None else np.arange(len(g)))[pos]
    fant = gp.fantasy(subset=idx)
    for i in pick:
        fant.add(g[i])
    by_position = gp.fantasy(subset=idx)
    for j in (pos if idx is not None else pick):
        by_position.add_candidate(int(j))
    assert np.array_equal(by_position.variance, fant.variance)
    ref = gp.fantasy(subset=idx)
    ref._column = lambda p: None  # type: ignore[method-assign]
    for i in pick:
        ref.add(g[i])
    for a, b in zip(fant.rows, ref.rows, strict=True):
        assert np.abs(a.lrow - b.lrow).max() < 1e-13 and abs(a.d - b.d) < 1e-13
        assert a.v is not None and b.v is not None and np.abs(a.v - b.v).max() < 1e-13
    told = GaussianProcess(GPHyperparameters(), grid=WS.grid, bounds=WS.bounds).fit(
        np.vstack([X, g[pick]]), np.concatenate([y, np.zeros(len(pick))]))
    s0 = told.grid_variance / told.signal_variance
    want = s0 if idx is None else s0[idx]
    assert np.abs(fant.variance / gp.signal_variance - want).max() < 1e-12


def test_rows_dtype_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    ws = Workspace(0.01, 0.01, nx=8, ny=8)
    monkeypatch.setenv("PALPATE_ROWS_DTYPE", "float32")
    assert GaussianProcess(grid=ws.grid).rows_dtype == np.float32
    assert GaussianProcess(grid=ws.grid, rows_dtype="float64").rows_dtype == np.float64  # an explicit choice wins
    monkeypatch.setenv("PALPATE_ROWS_DTYPE", "half")
    with pytest.raises(ConfigError, match="PALPATE_ROWS_DTYPE must be 'float64' or 'float32'; got 'half'"):
        GaussianProcess(grid=ws.grid)
    monkeypatch.delenv("PALPATE_ROWS_DTYPE")
    assert GaussianProcess(grid=ws.grid).rows_dtype == np.float64


def _posterior_on_grid(gp: GaussianProcess) -> tuple[np.ndarray, np.ndarray]:
    return np.array(gp.grid_mean), np.array(gp.grid_std)


def test_grid_rows_of_a_collected_gp_are_reused_and_change_no_value() -> None:
    import gc

    from palpate.gp import model

    X, y = _data(45, seed=3)
    ref = GaussianProcess(grid=WS.grid).add(X, y)
    expected = _posterior_on_grid(ref)
    pred = ref.predict(WS.grid)
    gc.collect()
    model._SPARE_ROWS._free.clear()
    # another GP of the grid's shape, filled with other data, then dropped (a GP holds
    # no reference cycle: it is freed at once)
    other = GaussianProcess(grid=WS.grid).add(*_data(60, seed=4))
    address = other._V.__array_interface__["data"][0]
    del other
    assert len(model._SPARE_ROWS._free) == 1
    gp = GaussianProcess(grid=WS.grid)
    assert not model._SPARE_ROWS._free
    assert gp._V.__array_interface__["data"][0] == address  # the collected GP's buffer, written over
    gp.add(X, y)
    mu, sd = _posterior_on_grid(gp)
    np.testing.assert_array_equal(mu, expected[0])
    np.testing.assert_array_equal(sd, expected[1])
    np.testing.assert_allclose(mu, pred[0], atol=1e-9)
    np.testing.assert_allclose(sd, pred[1], atol=1e-9)


def test_grid_rows_still_viewed_are_not_reused() -> None:
    import gc

    from palpate.gp import model

    gc.collect()
    model._SPARE_ROWS._free.clear()
    first = GaussianProcess(grid=WS.grid).add(*_data(30, seed=5))
    rows = first._V[:30]  # a view of its buffer outlives the GP
    kept = rows.copy()
    del first
    assert not model._SPARE_ROWS._free
    second = GaussianProcess(grid=WS.grid).add(*_data(30, seed=6))
    assert not np.shares_memory(second._V, rows)
    np.testing.assert_array_equal(rows, kept)
