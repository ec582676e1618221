"""Lazy grid columns against the eager reference (every told block updates every column).

The lazy GP stores each told block's kernel rows and brings a column's grid rows up to
date only when asked: its mean, its variance (bounded while stale, exact once current),
its fantasies and its covariances must equal the eager GP's.
"""

from __future__ import annotations

import numpy as np
import pytest

from palpate.errors import ConfigError
from palpate.geometry import Workspace
from palpate.gp import GaussianProcess, GPHyperparameters
from palpate.gp.model import LAZY_COLUMNS_ENV

WS = Workspace(origin=(0.0, 0.0), width=0.03, height=0.02, nx=60, ny=40)


def _pair(kernel: str = "matern32", **kw: object) -> tuple[GaussianProcess, GaussianProcess]:
    hp = GPHyperparameters(kernel=kernel)
    lazy = GaussianProcess(hp, grid=WS.grid, bounds=WS.bounds, mean="baseline", lazy_columns=True, **kw)  # type: ignore[arg-type]
    eager = GaussianProcess(hp, grid=WS.grid, bounds=WS.bounds, mean="baseline", lazy_columns=False, **kw)  # type: ignore[arg-type]
    assert lazy.columns_deferred and not eager.columns_deferred
    return lazy, eager


def _blocks(seed: int, sizes: tuple[int, ...]) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(WS.grid), sum(sizes), replace=False)
    X = np.array(WS.grid[idx])
    y = np.sin(X[:, 0] * 300) + np.cos(X[:, 1] * 200) + rng.normal(0, 0.05, len(X))
    out, lo = [], 0
    for s in sizes:
        out.append((X[lo : lo + s], y[lo : lo + s]))
        lo += s
    return out


@pytest.mark.parametrize("kernel", ["se", "matern32"])
def test_lazy_columns_give_the_eager_mean_bound_and_variance(kernel: str) -> None:
    lazy, eager = _pair(kernel)
    rng = np.random.default_rng(1)
    scale = None
    for X, y in _blocks(2, (5, 10, 10, 1, 10, 20)):
        lazy.add(X, y)
        eager.add(X, y)
        scale = float(np.ptp(eager.y))
        # the mean from the stored kernel rows, with no column brought up to date
        assert np.abs(lazy.grid_mean - eager.grid_mean).max() < 1e-12 * scale
        # every stale column's bound is at least its variance; current columns are exact
        bound, var = lazy.grid_variance_bound, eager.grid_variance
        current = lazy.columns_current()
        assert np.all(bound >= var - 1e-12 * scale**2)
        assert np.array_equal(bound[current], lazy._s0[current] * lazy.signal_variance)
        assert np.abs(bound[current] - var[current]).max(initial=0.0) < 1e-12 * scale**2
        # bring a random part up to date: exactly the eager rows and variance there
        part = np.sort(rng.choice(len(WS.grid), 300, replace=False))
        lazy.refresh_columns(part)
        assert lazy.columns_current(part).all()
        assert lazy._V is not None and eager._V is not None
        n = eager.n
        assert np.abs(lazy._V[:n, part] - eager._V[:n, part]).max() < 1e-13
        assert np.abs(lazy.grid_variance_bound[part] - var[part]).max() < 1e-12 * scale**2
    assert scale is not None
    assert not lazy.columns_current().all()  # something was left stale: the test means something
    assert np.abs(lazy.grid_variance - eager.grid_variance).max() < 1e-12 * scale**2
    assert lazy.columns_current().all()
    idx = np.array([3, 400, 401, 1999])
    assert np.abs(lazy.grid_covariance(idx) - eager.grid_covariance(idx)).max() < 1e-12 * scale**2


def test_lazy_fantasies_reused_rows_targets_and_kernel_switches_match_the_eager_gp() -> None:
    lazy, eager = _pair("matern32")
    blocks = _blocks(3, (8, 10, 10, 10))
    for X, y in blocks[:2]:
        lazy.add(X, y)
        eager.add(X, y)
    scale = float(np.ptp(eager.y))
    sub = np.arange(0, len(WS.grid), 7)
    fl, fe = lazy.fantasy(subset=sub), eager.fantasy(subset=sub)
    for j in (2, 50, 51, 300):
        fl.add_candidate(j)
        fe.add_candidate(j)
    assert np.abs(fl.variance - fe.variance).max() < 1e-12 * scale**2
    # a whole-grid fantasy's rows reused by the real update
    X, y = blocks[2]
    full_l, full_e = lazy.fantasy(), eager.fantasy()
    for p in X:
        full_l.add(p)
        full_e.add(p)
    lazy.add(X, y, fantasy=full_l)
    eager.add(X, y, fantasy=full_e)
    assert np.abs(lazy.grid_mean - eager.grid_mean).max() < 1e-12 * scale
    # new targets, a kernel switch and back (the kept factorisation extended), more data
    y2 = eager.y + 0.1 * np.cos(eager.X[:, 0] * 500)
    lazy.set_targets(y2)
    eager.set_targets(y2)
    assert np.abs(lazy.grid_mean - eager.grid_mean).max() < 1e-12 * scale
    for kernel in ("se", "matern32"):
        lazy.set_hyperparameters(lazy.hyper.with_(kernel=kernel))
        eager.set_hyperparameters(eager.hyper.with_(kernel=kernel))
        X, y = blocks[3] if kernel == "se" else _blocks(4, (6,))[0]
        lazy.add(X, y)
        eager.add(X, y)
        assert np.abs(lazy.grid_mean - eager.grid_mean).max() < 1e-12 * scale
        assert np.abs(lazy.grid_variance - eager.grid_variance).max() < 1e-12 * scale**2
    # a point off the lattice updates every column
    off = np.array([[0.01234, 0.00777]])
    lazy.add(off, [0.3])
    eager.add(off, [0.3])
    assert lazy.columns_current().all()
    assert np.abs(lazy.grid_mean - eager.grid_mean).max() < 1e-12 * scale
    assert np.abs(lazy.grid_variance - eager.grid_variance).max() < 1e-12 * scale**2


def test_lazy_columns_leave_for_the_eager_update_when_the_kernel_rows_pass_the_budget() -> None:
    # room for 40 samples of grid and kernel rows, 80 of grid rows alone
    budget = 80 * len(WS.grid) * 8
    lazy, eager = _pair("matern32", memory_budget=budget)
    for X, y in _blocks(5, (10, 20, 20, 10)):
        lazy.add(X, y)
        eager.add(X, y)
    assert not lazy.columns_deferred  # 60 samples: the kernel rows were dropped
    scale = float(np.ptp(eager.y))
    assert np.abs(lazy.grid_mean - eager.grid_mean).max() < 1e-12 * scale
    assert np.abs(lazy.grid_variance - eager.grid_variance).max() < 1e-12 * scale**2


def test_lazy_columns_apply_to_float64_lattice_grids_and_follow_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    hp = GPHyperparameters()
    assert not GaussianProcess(hp, grid=WS.grid, rows_dtype="float32", lazy_columns=True).columns_deferred
    shuffled = np.asarray(WS.grid)[np.random.default_rng(0).permutation(len(WS.grid))]
    assert not GaussianProcess(hp, grid=shuffled, lazy_columns=True).columns_deferred
    monkeypatch.setenv(LAZY_COLUMNS_ENV, "1")
    assert GaussianProcess(hp, grid=WS.grid).columns_deferred
    monkeypatch.setenv(LAZY_COLUMNS_ENV, "0")
    assert not GaussianProcess(hp, grid=WS.grid).columns_deferred
    monkeypatch.setenv(LAZY_COLUMNS_ENV, "yes")
    with pytest.raises(ConfigError, match="PALPATE_LAZY_COLUMNS"):
        GaussianProcess(hp, grid=WS.grid)
