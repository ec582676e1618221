"""Exact GP regression on surface points, incremental, with a cached candidate grid.

The model (thesis eqs. 3.1-3.2, with a mean basis):

    y = H(x) beta + f(x) + eps,  f ~ GP(0, s_f^2 k),  eps ~ N(0, s_n^2)

with ``k`` a unit-variance kernel, ``H`` a mean basis (none, a constant, or a linear
trend ``[1, x, y]``) whose coefficients ``beta`` have a vague prior (generalised least
squares, i.e. ordinary / universal kriging), and ``s_f``, ``s_n`` given as fractions of
a data *scale* (by default the observed measurement range) so that one set of defaults
fits any probe's units.

Because the posterior mean depends on the kernel only through ``K0 + r^2 I`` with
``r = s_n / s_f``, the Cholesky factor ``L`` of that matrix is independent of the scale.
The model keeps ``L`` and, for a fixed candidate grid of ``N`` points, the rows
``V = L^-1 K0(X, grid)``, so that adding a point costs O(n N) instead of a refit:

    mu(grid)  = H_g beta + V^T a - (V^T B) beta,   a = L^-1 y,  B = L^-1 H(X)
    var(grid) = s_f^2 (1 - colsum(V * V))          (latent f, beta plugged in)

Variance-only conditioning (:meth:`GaussianProcess.fantasy`) extends the same factor
with hypothetical points and shares its rows with the later real update.

This module is longer than the others on purpose: the factor ``L``, the grid rows ``V``,
the jitter and the mean basis are one invariant that every method of
:class:`GaussianProcess` keeps, and splitting the class would spread that invariant over
several files.
"""

from __future__ import annotations

import math
import os
import sys
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import blas, cho_solve, solve_triangular

from palpate.errors import ConfigError, DataError, GeometryError, NumericalFailure
from palpate.geometry import as_points
from palpate.gp.kernels import KERNELS, Kernel, lattice_axes, make_kernel, on_lattice

__all__ = ["GPHyperparameters", "GaussianProcess", "Fantasy", "MeanBasis"]

F64 = NDArray[np.float64]
MeanBasis = Literal["zero", "constant", "baseline", "linear"]

#: Default bound on any (grid points x samples) float64 matrix the GP allocates, bytes.
DEFAULT_MEMORY_BUDGET = 512 * 2**20

#: Environment variable naming the storage of the cached grid rows of a GP made without
#: ``rows_dtype`` (``float64`` when unset); worker processes inherit it.
ROWS_DTYPE_ENV = "PALPATE_ROWS_DTYPE"


@dataclass(frozen=True)
class GPHyperparameters:
    """Kernel, signal and noise of the GP.

    Attributes
    ----------
    lengthscale:
        Kernel lengthscale, metres (or an (lx, ly) pair). Default 2.5 mm: of the order
        of a stiff inclusion's edge width under the 2.25 mm tip, and a tenth of the
        thesis's 2.5 cm region.
    signal_std, noise_std:
        Prior standard deviation of the latent map and of the measurement noise, as
        fractions of the data scale (the observed range by default; absolute units
        when the model's ``scale`` is ``"absolute"``).
    kernel:
        ``matern32`` (default) , ``se`` (squared exponential, the thesis's choice) or
        ``matern12|52``. Matern 3/2 is the default because, measured on the thesis
        protocol, the smoother SE kernel overshoots at the sharp edge of a stiff
        inclusion, which drags ``min mu`` below the baseline and the implicit level
        with it (ILS-UCB at 1 % noise: 0.96 % error with SE, 0.11 % with Matern 3/2,
        both at 2.5 mm; ``palpate table31 --kernel se`` reproduces the SE numbers).
    """

    lengthscale: float | tuple[float, float] = 2.5e-3
    signal_std: float = 0.5
    noise_std: float = 0.05
    kernel: str = "matern32"

    def __post_init__(self) -> None:
        make_kernel(self.kernel, self.lengthscale)  # validates kernel and lengthscale
        for name in ("signal_std", "noise_std"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"GPHyperparameters.{name} must be finite and >= 0; got {v!r}")
        if self.signal_std <= 0:
            raise ConfigError(f"GPHyperparameters.signal_std must be > 0; got {self.signal_std!r}")
        if self.kernel not in KERNELS:
            raise ConfigError(f"unknown kernel {self.kernel!r}")

    def make_kernel(self) -> Kernel:
        return make_kernel(self.kernel, self.lengthscale)

    def with_(self, **changes: object) -> GPHyperparameters:
        return replace(self, **changes)  # type: ignore[arg-type]


def _pivot(d2: float, point: F64) -> float:
    """The new diagonal entry ``sqrt(d2)`` of a Cholesky factor extended by ``point``;
    ``NumericalFailure`` when ``d2`` is not safely positive (the point duplicates the data)."""
    if not d2 > 1e-14:
        raise NumericalFailure(
            f"Cholesky update failed at point {point.tolist()} (pivot {d2:.3e}); "
            "the point duplicates the data more closely than the noise allows: try a larger noise_std or jitter"
        )
    return math.sqrt(d2)


def _basis(points: F64, kind: MeanBasis, origin: F64, span: F64) -> F64:
    """Mean basis H (m, p) at points (m, 2): p = 0, 1 or 3."""
    m = len(points)
    if kind == "zero":
        return np.empty((m, 0))
    if kind in ("constant", "baseline"):
        return np.ones((m, 1))
    u = (points - origin) / span
    return np.column_stack([np.ones(m), u[:, 0], u[:, 1]])


#: The arrays that make up a factorisation (what set_hyperparameters keeps per hyper).
_STATE = ("_X", "_y", "_L", "_a", "_B", "_V", "_Va", "_VB", "_s0")

#: Most bytes of grid-row buffers kept for reuse by later GPs (:class:`_SpareRows`).
SPARE_ROWS_BYTES = 128 * 2**20


class _SpareRows:
    """Grid-row buffers of collected GPs, handed to the next GP of the same shape.

    A Table 3.1 GP's rows are one 41 MB ``np.empty`` block; glibc's allocator maps blocks
    of that size afresh and unmaps them when freed, so every new GP would first fault in
    and zero all the pages its rows touch (a table's trials paid it once each). A buffer is
    kept only when its owner held the sole reference (no view of it is alive) and the
    kept buffers stay within :data:`SPARE_ROWS_BYTES`. The rows of a GP are always
    written before they are read, so a reused buffer changes no value.
    """

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._free: list[NDArray[Any]] = []
        self._lock = threading.Lock()
        # what sys.getrefcount reports for an array held by one mapping entry alone, as
        # seen from _refs (the interpreter's count, measured rather than assumed)
        probe = {"a": np.empty(1)}
        self._sole = self._refs(probe, "a")

    @staticmethod
    def _refs(holder: Mapping[str, object], key: str) -> int:
        return sys.getrefcount(holder[key])

    def take(self, shape: tuple[int, int], dtype: np.dtype[Any]) -> NDArray[Any]:
        """A kept buffer of ``shape`` and ``dtype`` (uninitialised), else a new one."""
        with self._lock:
            for i, a in enumerate(self._free):
                if a.shape == shape and a.dtype == dtype:
                    return self._free.pop(i)
        return np.empty(shape, dtype=dtype)

    def give(self, holder: Mapping[str, object], key: str) -> None:
        """Keep ``holder[key]`` when it is an owned array that nothing else references."""
        a = holder.get(key)
        if not (isinstance(a, np.ndarray) and a.base is None and a.flags.writeable and a.nbytes <= self.limit):
            return
        del a
        if self._refs(holder, key) != self._sole:
            return  # a view or another object still holds it
        with self._lock:
            kept = sum(b.nbytes for b in self._free)
            arr = holder[key]
            assert isinstance(arr, np.ndarray)
            while self._free and kept + arr.nbytes > self.limit:
                kept -= self._free.pop(0).nbytes
            self._free.append(arr)


_SPARE_ROWS = _SpareRows(SPARE_ROWS_BYTES)


@dataclass
class _Rows:
    """One point's contribution to the factor: L row ``l`` and diagonal ``d``, grid row ``v``."""

    x: F64
    lrow: F64
    d: float
    v: F64 | None


@dataclass
class Fantasy:
    """Variance-only conditioning of a GP on hypothetical points (mean unchanged).

    Created by :meth:`GaussianProcess.fantasy`; :meth:`add` conditions on one more
    point. ``variance`` is the grid's latent variance (N,) after all added points, in
    the same units as :attr:`GaussianProcess.grid_variance` — or, for a fantasy made
    with ``subset``, the variance (len(subset),) at those grid indices only, which costs
    proportionally less (its rows are then not reused by a later real update).
    """

    gp: GaussianProcess
    version: int
    s0: F64
    rows: list[_Rows] = field(default_factory=list)
    subset: NDArray[np.intp] | None = None
    _V: F64 | None = field(default=None, repr=False)
    _grid: F64 | None = field(default=None, repr=False)
    _Vbase: F64 | None = field(default=None, repr=False)
    _order: NDArray[np.intp] | None = field(default=None, repr=False)

    @property
    def points(self) -> F64:
        return np.array([r.x for r in self.rows]).reshape(-1, 2)

    @property
    def variance(self) -> F64:
        return self.s0 * self.gp.signal_variance

    def add(self, x: ArrayLike) -> Fantasy:
        """Condition on a hypothetical noisy observation at ``x`` (2,), metres."""
        return self._add(as_points(x, name="fantasy point")[0], None)

    def add_candidate(self, j: int) -> Fantasy:
        """Condition on candidate ``j``: the ``j``-th of ``subset`` (or grid point ``j``
        without a subset), the same as ``add`` of that point."""
        idx = int(j) if self.subset is None else int(self.subset[j])
        assert self.gp.grid is not None
        return self._add(self.gp.grid[idx], int(j))

    def _add(self, p: F64, j: int | None) -> Fantasy:
        gp = self.gp
        if gp.version != self.version:
            raise DataError("this fantasy is stale: the GP was updated after it was made")
        m = len(self.rows)
        width = len(self.s0)
        if self._V is None or m >= len(self._V):
            cap = max(16, 2 * m)
            if self._Vbase is not None:
                # the pending rows follow the base rows in one block: one product for both
                n = len(self._Vbase)
                block = np.empty((n + cap, width))
                block[:n] = self._Vbase
                if self._V is not None and m:
                    block[n : n + m] = self._V[:m]
                self._Vbase, self._V = block[:n], block[n:]
            else:
                grown = np.empty((cap, width))
                if self._V is not None and m:
                    grown[:m] = self._V[:m]
                self._V = grown
        if j is None or not self._columns_usable():
            j = self._column(p)
        if j is None:
            row = gp._new_row(p, self.rows, with_grid=True, pending_V=self._V, grid_pts=self._grid,
                              Vbase=self._Vbase, grid_idx=self.subset)
        else:
            row = self._candidate_row(p, j)
        assert row.v is not None
        self._V[m] = row.v
        row.v = self._V[m]
        self.s0 -= row.v * row.v
        np.maximum(self.s0, 0.0, out=self.s0)
        self.rows.append(row)
        return self

    def _columns_usable(self) -> bool:
        """Whether a candidate's factor row can be read from the grid rows."""
        return self.gp._V is not None

    def _column(self, p: F64) -> int | None:
        """Column of the fantasy's rows at ``p`` (2,) when ``p`` is one of its grid points,
        else None."""
        gp = self.gp
        if gp._lattice is None or not self._columns_usable():
            return None
        cell = gp._cell_of(p)
        if cell is None:
            return None
        g = cell[1] * len(gp._lattice[0]) + cell[0]
        if self.subset is None:
            return g
        if self._order is None:
            self._order = np.argsort(self.subset, kind="stable")
        k = int(np.searchsorted(self.subset, g, sorter=self._order))
        if k < len(self._order) and self.subset[self._order[k]] == g:
            return int(self._order[k])
        return None

    def _candidate_row(self, p: F64, j: int) -> _Rows:
        """The factor row of candidate column ``j`` at ``p``: its row of ``L`` is column ``j``
        of the grid rows (``V = L^-1 K(X, grid)`` with the pending rows below), so no
        kernel against the data and no triangular solve; the same row as
        :meth:`GaussianProcess._new_row` up to rounding (a test checks it)."""
        gp = self.gp
        n, m = gp.n, len(self.rows)
        assert self._V is not None and gp._V is not None
        lrow = np.empty(n + m)
        if self._Vbase is not None:
            base = self._Vbase
            block = base.base if base.base is not None and base.base is self._V.base else None
        else:
            base = gp._V[:n]
            block = None
        lrow[:n] = base[:, j]
        lrow[n:] = self._V[:m, j]
        d = _pivot(1.0 + gp.jitter_used - float(lrow @ lrow), p)
        if self.subset is None:
            kg = gp._grid_kernel(p[None, :])[0]
            if n:
                kg -= gp._rows_product(lrow[:n])
            if m:
                kg -= lrow[n:] @ self._V[:m]
        else:
            kg = gp._subset_kernel(p, self._grid, self.subset, j)  # type: ignore[arg-type]
            if block is not None:
                kg -= lrow @ block[: n + m]
            else:
                kg -= lrow[:n] @ base
                if m:
                    kg -= lrow[n:] @ self._V[:m]
        kg /= d
        return _Rows(x=p.copy(), lrow=lrow, d=d, v=kg)


class GaussianProcess:
    """Exact GP with incremental updates and an optional cached candidate grid.

    Parameters
    ----------
    hyper:
        :class:`GPHyperparameters`.
    grid:
        Optional candidate points (N, 2), metres, over which mean and variance are kept
        up to date as data arrive (``grid_mean``, ``grid_variance``).
    mean:
        Mean basis: ``"zero"``; ``"constant"`` (the generalised-least-squares constant,
        i.e. ordinary kriging); ``"baseline"`` (default in sessions: a constant equal to
        the ``baseline_quantile`` of the observed values, so unexplored tissue reverts to
        the healthy baseline rather than to the average of boundary-seeking samples); or
        ``"linear"`` (a GLS trend in x and y, universal kriging).
    scale:
        ``"range"`` (default): ``signal_std`` and ``noise_std`` are fractions of the
        observed range of y; ``"absolute"``: they are in y's units.
    jitter:
        Floor on the noise-to-signal variance ratio added to the diagonal, so duplicate
        points never make the factor singular. The ratio used is ``jitter_used``.
    memory_budget:
        Largest (grid x samples) matrix of grid rows allowed, bytes; adding a point
        beyond it raises ``NumericalFailure`` before allocating (use a scalable model).
    rows_dtype:
        Storage of the cached grid rows ``V``: ``"float64"`` (the reference) or
        ``"float32"`` (half the memory and memory traffic); None takes
        ``$PALPATE_ROWS_DTYPE`` (:data:`ROWS_DTYPE_ENV`), else float64. With float32, a
        block of new lattice points (every told batch of a simulated session) is updated
        in float32 arithmetic (``sgemm`` and ``strsm`` on the stored rows) and each
        block's increments of the running mean and variance sums are added to float64
        sums; the other paths (points off the lattice, single rows, fantasies) widen the
        stored rows to float64 block by block and take each new row's sums before it is
        rounded. The error is float32 rounding (relative 6e-8) propagated through later
        rows.
    """

    def __init__(
        self,
        hyper: GPHyperparameters | None = None,
        *,
        grid: ArrayLike | None = None,
        mean: MeanBasis = "constant",
        scale: Literal["range", "absolute"] = "range",
        jitter: float = 1e-8,
        memory_budget: int = DEFAULT_MEMORY_BUDGET,
        bounds: tuple[float, float, float, float] | None = None,
        baseline_quantile: float = 0.1,
        rows_dtype: Literal["float64", "float32"] | None = None,
    ) -> None:
        self.hyper = hyper or GPHyperparameters()
        if rows_dtype is None:
            rows_dtype = os.environ.get(ROWS_DTYPE_ENV) or "float64"  # type: ignore[assignment]
            if rows_dtype not in ("float64", "float32"):
                raise ConfigError(f"${ROWS_DTYPE_ENV} must be 'float64' or 'float32'; got {rows_dtype!r}")
        if rows_dtype not in ("float64", "float32"):
            raise ConfigError(f"rows_dtype must be 'float64' or 'float32'; got {rows_dtype!r}")
        self.rows_dtype = np.dtype(rows_dtype)
        if mean not in ("zero", "constant", "baseline", "linear"):
            raise ConfigError(f"mean must be 'zero', 'constant', 'baseline' or 'linear'; got {mean!r}")
        if not (0.0 <= baseline_quantile <= 1.0):
            raise ConfigError(f"baseline_quantile must be in [0, 1]; got {baseline_quantile!r}")
        self.baseline_quantile = float(baseline_quantile)
        if scale not in ("range", "absolute"):
            raise ConfigError(f"scale must be 'range' or 'absolute'; got {scale!r}")
        if not (jitter >= 0 and math.isfinite(jitter)):
            raise ConfigError(f"jitter must be >= 0; got {jitter!r}")
        self.mean_kind: MeanBasis = mean
        self.scale_kind = scale
        self.jitter = float(jitter)
        self.memory_budget = int(memory_budget)
        self.kernel = self.hyper.make_kernel()
        self.grid: F64 | None = None if grid is None else as_points(grid, name="grid")
        # A lattice grid (a Workspace's) has its kernel rows built from per-axis terms.
        self._lattice = None if self.grid is None else lattice_axes(self.grid)
        self._offset_table: tuple[Kernel, F64] | None = None
        self._offset_table2: tuple[F64, F64] | None = None
        self._offset_table2_32: NDArray[np.float32] | None = None
        self._scratch: NDArray[np.float32] | None = None
        self._subset_cells: tuple[NDArray[np.intp], NDArray[np.intp]] | None = None
        # Factorisations under other hyperparameters, kept by set_hyperparameters so that
        # switching back extends them with the new data instead of refactoring everything.
        self._stash: dict[GPHyperparameters, dict[str, object]] = {}
        if bounds is None:
            ref = self.grid if self.grid is not None else np.array([[0.0, 0.0], [1.0, 1.0]])
            # per column: numpy's axis-0 reduction of an (N, 2) array is slow
            lo = np.array([ref[:, 0].min(), ref[:, 1].min()])
            hi = np.array([ref[:, 0].max(), ref[:, 1].max()])
        else:
            lo, hi = np.array(bounds[:2]), np.array(bounds[2:])
        self._origin = lo
        self._span = np.where(hi - lo > 0, hi - lo, 1.0)
        self.version = 0
        self._scale_of: tuple[int, int] | None = None
        self._scale = 1.0
        self._reset()

    def __del__(self) -> None:
        # the grid rows, and those of kept factorisations, go to the next GP of this shape
        try:
            _SPARE_ROWS.give(self.__dict__, "_V")
            for state in self.__dict__.get("_stash", {}).values():
                _SPARE_ROWS.give(state, "_V")
        except (AttributeError, TypeError):  # interpreter shutdown: module globals are gone
            pass

    # --- state -------------------------------------------------------------------
    def _reset(self) -> None:
        # Room for a Table 3.1 session's 105 samples without a copy of the grid rows (pages
        # of rows not yet written cost nothing), within the memory budget.
        cap = 128
        if self.grid is not None:
            cap = max(16, min(cap, self.memory_budget // (self.rows_dtype.itemsize * max(self.n_grid, 1))))
        self.n = 0
        self._X = np.empty((cap, 2))
        self._y = np.empty(cap)
        self._L = np.zeros((cap, cap))
        self._a = np.empty(cap)
        p = self.p
        self._B = np.empty((cap, p))
        N = self.n_grid
        _SPARE_ROWS.give(self.__dict__, "_V")  # the rows being replaced, unless a kept factorisation holds them
        self._V = _SPARE_ROWS.take((cap, N), self.rows_dtype) if self.grid is not None else None
        self._Va = np.zeros(N)
        self._VB = np.zeros((N, p))
        self._s0 = np.ones(N)
        self._Hg = _basis(self.grid, self.mean_kind, self._origin, self._span) if self.grid is not None else None
        self.version += 1

    @property
    def p(self) -> int:
        return {"zero": 0, "constant": 1, "baseline": 1, "linear": 3}[self.mean_kind]

    @property
    def n_grid(self) -> int:
        return 0 if self.grid is None else len(self.grid)

    @property
    def X(self) -> F64:
        """Training inputs (n, 2), metres (a read-only view)."""
        v = self._X[: self.n]
        v.setflags(write=False)
        return v

    @property
    def y(self) -> F64:
        """Training targets (n,) (a read-only view)."""
        v = self._y[: self.n]
        v.setflags(write=False)
        return v

    @property
    def noise_ratio2(self) -> float:
        r = self.hyper.noise_std / self.hyper.signal_std
        return r * r

    @property
    def jitter_used(self) -> float:
        """The variance ratio actually added to the diagonal of ``K0``."""
        return max(self.noise_ratio2, self.jitter)

    @property
    def scale(self) -> float:
        """Data scale: the observed range of y (1.0 before two distinct values arrive)."""
        if self.scale_kind == "absolute" or self.n == 0:
            return 1.0
        key = (self.version, self.n)
        if self._scale_of != key:  # once per state: every pick of a batch reads it
            r = float(self._y[: self.n].max() - self._y[: self.n].min())
            self._scale_of, self._scale = key, (r if r > 0 else 1.0)
        return self._scale

    @property
    def signal_variance(self) -> float:
        return (self.hyper.signal_std * self.scale) ** 2

    @property
    def noise_variance(self) -> float:
        return self.signal_variance * self.jitter_used

    # --- adding data ---------------------------------------------------------------
    def _ensure_capacity(self, n_new: int) -> None:
        need = self.n + n_new
        size = self.rows_dtype.itemsize
        if self.grid is not None and need * self.n_grid * size > self.memory_budget:
            raise NumericalFailure(
                f"the exact GP would hold a {need} x {self.n_grid} {self.rows_dtype.name} matrix "
                f"({need * self.n_grid * size / 2**20:.0f} MiB), over its memory budget of "
                f"{self.memory_budget / 2**20:.0f} MiB; use a scalable model or raise memory_budget"
            )
        cap = len(self._y)
        if need <= cap:
            return
        new = max(need, 2 * cap)
        if self.grid is not None:
            new = max(need, min(new, self.memory_budget // (size * max(self.n_grid, 1))))
        n = self.n
        X = np.empty((new, 2))
        X[:n] = self._X[:n]
        y = np.empty(new)
        y[:n] = self._y[:n]
        L = np.zeros((new, new))
        L[:n, :n] = self._L[:n, :n]
        a = np.empty(new)
        a[:n] = self._a[:n]
        B = np.empty((new, self.p))
        B[:n] = self._B[:n]
        self._X, self._y, self._L, self._a, self._B = X, y, L, a, B
        if self._V is not None:
            V = _SPARE_ROWS.take((new, self.n_grid), self.rows_dtype)
            V[:n] = self._V[:n]
            self._V = V

    def _new_row(
        self,
        x: F64,
        pending: Sequence[_Rows],
        *,
        with_grid: bool,
        pending_V: F64 | None = None,
        grid_pts: F64 | None = None,
        Vbase: F64 | None = None,
        grid_idx: NDArray[np.intp] | None = None,
    ) -> _Rows:
        """Factor row for point x given the current data plus ``pending`` extra rows.

        The grid row is computed over ``grid_pts`` with base rows ``Vbase`` (n, M) when
        given (a subset of the grid), else over the whole grid.
        """
        n, m = self.n, len(pending)
        k = np.empty(n + m)
        if n:
            k[:n] = self.kernel(x[None, :], self._X[:n])[0]
        if m:
            # one call for the pending points (elementwise: the same values as one call each)
            k[n:] = self.kernel(x[None, :], np.array([r.x for r in pending]))[0]
        lrow = np.empty(n + m)
        if n:
            lrow[:n] = solve_triangular(self._L[:n, :n], k[:n], lower=True, check_finite=False)
        for j, r in enumerate(pending):
            lrow[n + j] = (k[n + j] - r.lrow[: n + j] @ lrow[: n + j]) / r.d
        d = _pivot(1.0 + self.jitter_used - float(lrow @ lrow), x)
        v = None
        if with_grid and self.grid is not None:
            if grid_pts is None:
                kg = self._grid_kernel(x[None, :])[0]
            else:
                kg = self._subset_kernel(x, grid_pts, grid_idx)
            if n:
                assert self._V is not None
                kg -= self._rows_product(lrow[:n]) if Vbase is None else lrow[:n] @ Vbase
            if m:
                if pending_V is not None:
                    kg -= lrow[n:] @ pending_V[:m]
                else:
                    for j, r in enumerate(pending):
                        assert r.v is not None
                        kg -= lrow[n + j] * r.v
            kg /= d
            v = kg
        return _Rows(x=x.copy(), lrow=lrow, d=d, v=v)

    def add(self, X: ArrayLike, y: ArrayLike, *, fantasy: Fantasy | None = None) -> GaussianProcess:
        """Condition on observations ``y`` (m,) at ``X`` (m, 2) metres; returns self.

        If ``fantasy`` was made on the current state and its points are exactly ``X``
        (in any order), its factor rows are reused and the update costs O(m n) plus
        O(m N) on the grid. Raises ``DataError`` (and changes nothing) on non-finite or
        mis-shaped input.
        """
        Xa = _data_points(X)
        ya = np.asarray(y, dtype=np.float64).reshape(-1)
        if len(ya) != len(Xa):
            raise DataError(f"X has {len(Xa)} points but y has {len(ya)} values")
        if not np.all(np.isfinite(ya)):
            i = int(np.argwhere(~np.isfinite(ya))[0, 0])
            raise DataError(f"y must be finite; y[{i}] = {ya[i]!r} (the sample is not used)")
        if len(Xa) == 0:
            return self
        rows: list[_Rows] | None = None
        if fantasy is not None and fantasy.subset is None and fantasy.version == self.version and len(fantasy.rows) == len(Xa):
            fx = fantasy.points
            order = _match_rows(fx, Xa)
            if order is not None:
                rows = fantasy.rows
                Xa, ya = Xa[order], ya[order]
        self._ensure_capacity(len(Xa))
        if rows is None:
            self._add_block(Xa, ya)
        else:
            self._add_rows(rows, ya)
        self.version += 1
        return self

    def _add_rows(self, rows: Sequence[_Rows], y: F64) -> None:
        n0 = self.n
        block = self._V is not None and self._V.dtype == np.float64 and all(r.v is not None for r in rows)
        for r, yi in zip(rows, y, strict=True):
            n = self.n
            self._X[n] = r.x
            self._y[n] = yi
            self._L[n, :n] = r.lrow
            self._L[n, n] = r.d
            h = _basis(r.x[None, :], self.mean_kind, self._origin, self._span)[0]
            self._a[n] = (yi - r.lrow @ self._a[:n]) / r.d
            self._B[n] = (h - r.lrow @ self._B[:n]) / r.d
            if self._V is not None and r.v is not None:
                self._V[n] = r.v
                if not block:
                    self._grid_absorb(n, r.v[None, :])
            self.n = n + 1
        if block:
            assert self._V is not None
            self._grid_absorb(n0, self._V[n0 : self.n])  # the rows as stored: float64, unrounded

    def _add_block(self, Xn: F64, yn: F64) -> None:
        n, m = self.n, len(Xn)
        K12 = self.kernel(self._X[:n], Xn) if n else np.empty((0, m))
        K22 = self.kernel(Xn, Xn)
        K22[np.diag_indices(m)] += self.jitter_used
        if n:
            L12 = solve_triangular(self._L[:n, :n], K12, lower=True, check_finite=False)
            S = K22 - L12.T @ L12
        else:
            L12 = K12
            S = K22
        try:
            L22 = np.linalg.cholesky(S)
        except np.linalg.LinAlgError as exc:
            raise NumericalFailure(
                f"Cholesky of the {m} new points failed (smallest diagonal {np.min(np.diag(S)):.3e}); "
                "points duplicate each other more closely than the noise allows: try a larger noise_std or jitter"
            ) from exc
        H = _basis(Xn, self.mean_kind, self._origin, self._span)
        sl = slice(n, n + m)
        self._X[sl] = Xn
        self._y[sl] = yn
        self._L[sl, :n] = L12.T
        self._L[sl, sl] = L22
        self._a[sl] = solve_triangular(L22, yn - L12.T @ self._a[:n], lower=True, check_finite=False)
        self._B[sl] = solve_triangular(L22, H - L12.T @ self._B[:n], lower=True, check_finite=False)
        if self._V is not None and not self._add_block_in_place(n, m, Xn, L12, L22):
            assert self.grid is not None
            step = self._grid_chunk(m)
            if self._lattice is not None:
                nx = len(self._lattice[0])
                step = max(nx, step - step % nx)
            for c0 in range(0, self.n_grid, step):
                c1 = min(self.n_grid, c0 + step)
                Kg = self._grid_kernel(Xn, c0, c1)
                if n:
                    Kg -= self._rows_product(L12.T, c0, c1)
                Vn = solve_triangular(L22, Kg, lower=True, check_finite=False)
                self._V[sl, c0:c1] = Vn
                self._grid_absorb(n, Vn, c0, c1)
        self.n = n + m

    def _add_block_in_place(self, n: int, m: int, Xn: F64, L12: F64, L22: F64) -> bool:
        """The grid rows of a block of new lattice points, written in place: each point's
        kernel row is copied from the offset table into its row of ``V``, then one BLAS
        ``dgemm`` subtracts ``L12^T V[:n]`` and one ``dtrsm`` applies ``L22^-1``, both on
        ``V``'s own memory (no (m, N) temporaries). Returns False (nothing done) where it
        does not apply: a grid that is not a lattice, points off it, or a block larger
        than one grid chunk. The same rows as the chunked path up to the order of rounding
        (a test checks it).

        With float32 rows the update is ``sgemm`` and ``strsm`` on the stored float32 rows
        (float32 arithmetic, half the memory traffic of float64), and the running mean and
        variance sums take each block's increment (a sum of m float32 terms) in float64."""
        assert self._V is not None and self.grid is not None
        if self._lattice is None or self._grid_chunk(m) < self.n_grid:
            return False
        cells = self._lattice_cells(Xn)
        if cells is None:
            return False
        single = self._V.dtype == np.float32
        trsm = blas.strsm if single else blas.dtrsm
        xs, ys = self._lattice
        nx, ny = len(xs), len(ys)
        T2 = self._offsets2(self._V.dtype)
        Vs = self._V[n : n + m]
        for j, (cx, cy) in enumerate(cells):
            Vs[j].reshape(ny, nx)[:] = T2[ny - 1 - cy : 2 * ny - 1 - cy, nx - 1 - cx : 2 * nx - 1 - cx]
        Vt = Vs.T  # (N, m), Fortran-ordered: BLAS works on V's memory
        if n and single:
            # numpy's sgemm into a kept scratch block, then one subtraction: faster on these
            # skinny shapes than scipy's sgemm with beta = 1
            if self._scratch is None or len(self._scratch) < m:
                self._scratch = np.empty((max(m, 16), self.n_grid), dtype=np.float32)
            tmp = self._scratch[:m]
            np.matmul(L12.T.astype(np.float32), self._V[:n], out=tmp)
            Vs -= tmp
        elif n:
            out = blas.dgemm(-1.0, self._V[:n].T, np.asfortranarray(L12), beta=1.0, c=Vt, overwrite_c=1)
            if not np.shares_memory(out, Vt):
                Vt[:] = out
        out = trsm(1.0, np.asfortranarray(L22, dtype=self._V.dtype), Vt, side=1, lower=1, trans_a=1, overwrite_b=1)
        if not np.shares_memory(out, Vt):
            Vt[:] = out
        self._grid_absorb(n, Vs)
        return True

    def _offsets2(self, dtype: np.dtype | type = np.float64) -> F64:
        """The offset table mirrored about zero, (2 ny - 1, 2 nx - 1): entry
        ``[ny - 1 + dy, nx - 1 + dx]`` is ``_offsets()[|dy|, |dx|]``, so the kernel row of a
        lattice point is one rectangular slice of it (the same values, copied); in
        ``dtype`` (float64, or float32 rounded once for float32 grid rows)."""
        T = self._offsets()
        if self._offset_table2 is None or self._offset_table2[0] is not T:
            ny, nx = T.shape
            T2 = np.empty((2 * ny - 1, 2 * nx - 1))
            T2[ny - 1 :, nx - 1 :] = T
            T2[ny - 1 :, : nx - 1] = T[:, :0:-1]
            T2[: ny - 1] = T2[2 * ny - 2 : ny - 1 : -1]
            self._offset_table2 = (T, T2)
            self._offset_table2_32 = None
        if np.dtype(dtype) == np.float32:
            if self._offset_table2_32 is None:
                self._offset_table2_32 = self._offset_table2[1].astype(np.float32)
            return self._offset_table2_32  # type: ignore[return-value]
        return self._offset_table2[1]

    def _grid_kernel(self, A: F64, c0: int = 0, c1: int | None = None) -> F64:
        """``kernel(A, grid[c0:c1])`` (m, c1 - c0).

        On a lattice grid: rows of points that are themselves lattice points are gathered
        from the kernel's table of lattice offsets (:meth:`_offsets`), the others are built
        from per-axis terms (bitwise the values of ``kernel``) when the range covers whole
        rows of the lattice.
        """
        assert self.grid is not None
        c1 = self.n_grid if c1 is None else c1
        if self._lattice is not None:
            xs, ys = self._lattice
            nx = len(xs)
            if c0 % nx == 0 and c1 % nx == 0:
                cells = self._lattice_cells(A)
                if cells is not None:
                    T2 = self._offsets2()
                    ny = len(ys)
                    r0, r1 = c0 // nx, c1 // nx
                    out = np.empty((len(A), r1 - r0, nx))
                    for j, (cx, cy) in enumerate(cells):
                        out[j] = T2[ny - 1 + r0 - cy : ny - 1 + r1 - cy, nx - 1 - cx : 2 * nx - 1 - cx]
                    return out.reshape(len(A), c1 - c0)
                return on_lattice(self.kernel, A, xs, ys[c0 // nx : c1 // nx])
        return self.kernel(A, self.grid[c0:c1])

    def _subset_kernel(self, x: F64, pts: F64, idx: NDArray[np.intp] | None, j: int | None = None) -> F64:
        """``kernel(x, pts)[0]`` (M,) for grid points ``pts = grid[idx]`` (gathered from the
        offset table when ``x`` is a lattice point; the subset's lattice cells are kept
        while the same ``idx`` array comes back, as it does for every pick of a batch).
        ``j``: where ``x`` is the subset's own point ``grid[idx[j]]``, which names its
        lattice cell without a search."""
        if idx is not None and self._lattice is not None:
            nx, ny = len(self._lattice[0]), len(self._lattice[1])
            if j is not None:
                g = int(idx[j])
                cell: tuple[int, int] | None = (g % nx, g // nx)
            else:
                cell = self._cell_of(x)
            if cell is not None:
                if self._subset_cells is None or self._subset_cells[0] is not idx:
                    # flat positions in the mirrored table of offset (0, 0) from each point
                    self._subset_cells = (idx, (idx // nx + ny - 1) * (2 * nx - 1) + idx % nx + nx - 1)
                flat = self._subset_cells[1]
                return np.asarray(self._offsets2().ravel().take(flat - (cell[1] * (2 * nx - 1) + cell[0])))
        return np.asarray(self.kernel(x[None, :], pts)[0])

    def _cell_of(self, x: F64) -> tuple[int, int] | None:
        """``(ix, iy)`` when ``x`` (2,) is exactly a lattice point, else None."""
        assert self._lattice is not None
        xs, ys = self._lattice
        ix = int(np.searchsorted(xs, x[0]))
        iy = int(np.searchsorted(ys, x[1]))
        if ix < len(xs) and iy < len(ys) and xs[ix] == x[0] and ys[iy] == x[1]:
            return ix, iy
        return None

    def _lattice_cells(self, A: F64) -> list[tuple[int, int]] | None:
        """``(ix, iy)`` of each point of ``A`` (m, 2) that lies exactly on the lattice, or None
        when one does not."""
        assert self._lattice is not None
        xs, ys = self._lattice
        ix = np.clip(np.searchsorted(xs, A[:, 0]), 0, len(xs) - 1)
        iy = np.clip(np.searchsorted(ys, A[:, 1]), 0, len(ys) - 1)
        if not (np.array_equal(xs[ix], A[:, 0]) and np.array_equal(ys[iy], A[:, 1])):
            return None
        return list(zip(ix.tolist(), iy.tolist(), strict=True))

    def _offsets(self) -> F64:
        """The kernel between lattice points ``dy`` rows and ``dx`` columns apart, (ny, nx):
        the kernel row of the lattice's first point, so that a lattice point's row is a
        gather (on a uniform lattice the same values as ``kernel`` up to rounding: the
        distances are taken from the first point instead of each point)."""
        assert self._lattice is not None
        if self._offset_table is None or self._offset_table[0] is not self.kernel:
            xs, ys = self._lattice
            T = on_lattice(self.kernel, np.array([[xs[0], ys[0]]]), xs, ys).reshape(len(ys), len(xs))
            self._offset_table = (self.kernel, T)
        return self._offset_table[1]

    def _grid_chunk(self, rows: int) -> int:
        return max(256, int(min(self.memory_budget, 64 * 2**20) // (8 * max(rows, 1))))

    def _rows_product(self, W: F64, c0: int = 0, c1: int | None = None) -> F64:
        """``W @ V[:n, c0:c1]`` in float64, W (k, n) or (n,): float32 rows are widened a
        block of columns at a time (in cache), so the products accumulate in float64."""
        assert self._V is not None
        c1 = self.n_grid if c1 is None else c1
        Vn = self._V[: self.n, c0:c1]
        if self._V.dtype == np.float64:
            return np.asarray(W @ Vn)
        out = np.empty(W.shape[:-1] + (c1 - c0,))
        step = 4096
        for b0 in range(0, c1 - c0, step):
            b1 = min(c1 - c0, b0 + step)
            out[..., b0:b1] = W @ Vn[:, b0:b1].astype(np.float64)
        return out

    def _grid_absorb(self, i0: int, Vn: F64, c0: int = 0, c1: int | None = None) -> None:
        """Fold new factor rows ``Vn`` (k, c1 - c0), rows i0.. of V, into the grid's running
        sums (float64) over columns c0..c1: float64 rows before any rounding to the storage
        type, or the stored float32 rows of the in-place float32 update."""
        c1 = self.n_grid if c1 is None else c1
        i1 = i0 + len(Vn)
        if Vn.dtype == np.float32:
            # float32 rows (the in-place float32 update): each block's increment is a sum of
            # k float32 terms, added to the float64 running sums
            self._Va[c0:c1] += self._a[i0:i1].astype(np.float32) @ Vn
            if self.p:
                self._VB[c0:c1] += (self._B[i0:i1].T.astype(np.float32) @ Vn).T
        else:
            self._Va[c0:c1] += Vn.T @ self._a[i0:i1]
            if self.p:
                self._VB[c0:c1] += Vn.T @ self._B[i0:i1]
        s0 = self._s0[c0:c1]
        s0 -= np.einsum("ij,ij->j", Vn, Vn)
        np.maximum(s0, 0.0, out=s0)

    def fit(self, X: ArrayLike, y: ArrayLike) -> GaussianProcess:
        """Forget all data, then condition on ``y`` (n,) at ``X`` (n, 2); returns self."""
        Xa = _data_points(X)
        ya = np.asarray(y, dtype=np.float64).reshape(-1)
        if len(ya) != len(Xa) or not np.all(np.isfinite(ya)):
            raise DataError(f"fit needs finite y of the same length as X; got {len(Xa)} points and y of shape {ya.shape}")
        self._stash.clear()
        self._reset()
        return self.add(Xa, ya)

    def set_targets(self, y: ArrayLike) -> GaussianProcess:
        """Replace the targets of the told points by ``y`` (n,), in the order they were
        told, keeping the points and the factor; returns self.

        The Cholesky factor and the grid rows depend on the points only, so this costs
        two triangular solves and one (N, n) product: ``a = L^-1 y`` and the grid's
        running mean ``V^T a`` (from the stored rows; with ``rows_dtype="float32"`` the
        rounding of the stored rows enters it). The posterior equals that of a GP told
        ``y`` at the same points. Raises ``DataError`` (changing nothing) on non-finite
        or mis-sized ``y``.
        """
        n = self.n
        ya = new_targets(y, n)
        if n == 0:
            return self
        self._y[:n] = ya
        self._a[:n] = solve_triangular(self._L[:n, :n], ya, lower=True, check_finite=False)
        if self._V is not None:
            self._Va = self._rows_product(self._a[:n])
        self.version += 1
        return self

    def set_hyperparameters(self, hyper: GPHyperparameters) -> GaussianProcess:
        """Change hyperparameters and refactor the existing data; returns self.

        The factorisation under the old hyperparameters is kept (one other set at a time,
        and only while both fit ``memory_budget``): switching back to them extends it with
        the data told since, O(m n N) for m new points, instead of refactoring all n
        (the same posterior up to rounding; a kernel choice that alternates between two
        candidates after every batch then costs one batch update per switch).
        """
        n = self.n
        X, y = self._X[:n].copy(), self._y[:n].copy()
        old = self.hyper
        keep = {k: getattr(self, k) for k in _STATE}
        keep["n"] = n
        self.hyper = hyper
        self.kernel = hyper.make_kernel()
        back = self._stash.pop(hyper, None)
        self._stash.clear()
        if self.grid is None or 2 * len(keep["_y"]) * self.n_grid * 8 <= self.memory_budget:
            self._stash[old] = keep
        if back is not None:
            n0 = int(back["n"])  # type: ignore[call-overload]
            Xb, yb = back["_X"], back["_y"]
            if n0 <= n and np.array_equal(Xb[:n0], X[:n0]) and np.array_equal(yb[:n0], y[:n0]):  # type: ignore[index]
                for k in _STATE:
                    setattr(self, k, back[k])
                self.n = n0
                self.version += 1
                if n0 < n:
                    self.add(X[n0:], y[n0:])
                return self
        self._reset()
        if len(X):
            self.add(X, y)
        return self

    # --- posterior -----------------------------------------------------------------
    def beta(self) -> F64:
        """GLS mean coefficients (p,) in y units (vague prior; a tiny ridge keeps it defined)."""
        p, n = self.p, self.n
        if p == 0:
            return np.empty(0)
        if n == 0:
            return np.zeros(p)
        if self.mean_kind == "baseline":
            return np.array([float(np.quantile(self._y[:n], self.baseline_quantile))])
        B = self._B[:n]
        A = B.T @ B
        A[np.diag_indices(p)] += 1e-10 * max(1.0, float(np.trace(A)) / p)
        return np.asarray(np.linalg.solve(A, B.T @ self._a[:n]), dtype=np.float64)

    def _loo_parts(self) -> tuple[F64, F64, F64]:
        """``(Kinv, alpha, c)``: ``K^-1``, ``alpha = K^-1 (y - H beta)``, ``c = alpha / diag(K^-1)``."""
        n = self.n
        L = self._L[:n, :n]
        beta = self.beta()
        resid = self._y[:n] - (_basis(self._X[:n], self.mean_kind, self._origin, self._span) @ beta if self.p else 0.0)
        Kinv = cho_solve((L, True), np.eye(n), check_finite=False)
        alpha = Kinv @ resid
        return Kinv, alpha, alpha / np.diag(Kinv)

    def loo_mean(self) -> F64:
        """Leave-one-out predictive means (n,) at the training inputs, y units.

        ``mu_-i(x_i) = y_i - [K^-1 (y - H beta)]_i / [K^-1]_ii`` (Rasmussen & Williams
        2006, eq. 5.12), with ``K`` the (noisy) training covariance. The hyperparameters
        (and with ``scale="range"`` the data scale) and the mean coefficients ``beta`` are
        held at their all-data values (exact for ``mean="zero"``; for the other bases the
        refit of ``beta`` without one sample is neglected).
        """
        if self.n == 0:
            return np.empty(0)
        _, _, c = self._loo_parts()
        return np.asarray(self._y[: self.n] - c, dtype=np.float64)

    def loo_grid_influence(self) -> tuple[F64, F64]:
        """``(W, c)`` with ``mu_-i(grid) = grid_mean - W[i] * c[i]``: the grid mean without sample ``i``.

        ``W`` (n, N) holds the predictor's weights ``[k(grid, X) K^-1]^T`` (row ``i``: how
        much the grid mean moves per unit of ``y_i``) and ``c = alpha / diag(K^-1)`` (n,),
        ``alpha = K^-1 (y - H beta)``; ``beta`` held fixed, as in :meth:`loo_mean`.
        """
        self._require_grid()
        n = self.n
        if n == 0:
            return np.empty((0, self.n_grid)), np.empty(0)
        assert self._V is not None
        W = solve_triangular(self._L[:n, :n], np.asarray(self._V[:n], dtype=np.float64), lower=True, trans="T",
                             check_finite=False)
        _, _, c = self._loo_parts()
        return np.asarray(W, dtype=np.float64), np.asarray(c, dtype=np.float64)

    def _require_grid(self) -> None:
        if self.grid is None:
            raise ConfigError("this GP was made without a grid; use predict(points)")

    @property
    def grid_mean(self) -> F64:
        """Posterior mean (N,) on the grid, y units."""
        self._require_grid()
        assert self._Hg is not None
        beta = self.beta()
        if self.p == 0:
            return self._Va.copy()
        return self._Hg @ beta + self._Va - self._VB @ beta

    def grid_trend(self) -> F64:
        """The fitted trend part ``H(grid) beta`` (N,) of the mean."""
        self._require_grid()
        assert self._Hg is not None
        return self._Hg @ self.beta() if self.p else np.zeros(self.n_grid)

    def trend(self, points: ArrayLike) -> F64:
        """The fitted trend ``H(x) beta`` (m,) at ``points`` (m, 2), metres (zeros without a basis)."""
        P = as_points(points)
        if not self.p:
            return np.zeros(len(P))
        return _basis(P, self.mean_kind, self._origin, self._span) @ self.beta()

    @property
    def grid_variance(self) -> F64:
        """Posterior latent variance (N,) on the grid, y units squared (never negative)."""
        self._require_grid()
        return self._s0 * self.signal_variance

    @property
    def grid_std(self) -> F64:
        return np.sqrt(self.grid_variance)

    def grid_covariance(self, indices: ArrayLike) -> F64:
        """Posterior latent covariance (m, m) between grid points ``indices`` (m,), y units squared.

        ``s_f^2 (K0(G, G) - V_G^T V_G)`` from the cached grid rows (beta plugged in, as
        for :attr:`grid_variance`, whose entries are its diagonal).
        """
        self._require_grid()
        assert self.grid is not None
        idx = np.asarray(indices, dtype=np.intp).reshape(-1)
        G = self.grid[idx]
        C = self.kernel(G, G)
        if self.n:
            assert self._V is not None
            Vg = self._V[: self.n, idx].astype(np.float64)
            C -= Vg.T @ Vg
        return C * self.signal_variance

    def predict(self, points: ArrayLike, *, chunk: int | None = None) -> tuple[F64, F64]:
        """Posterior mean and latent standard deviation, each (m,), at ``points`` (m, 2)."""
        P = as_points(points)
        n, m = self.n, len(P)
        beta = self.beta()
        H = _basis(P, self.mean_kind, self._origin, self._span)
        mu = np.empty(m)
        s0 = np.empty(m)
        step = chunk or self._grid_chunk(max(n, 1))
        for c0 in range(0, m, step):
            c1 = min(m, c0 + step)
            if n:
                Vc = solve_triangular(self._L[:n, :n], self.kernel(self._X[:n], P[c0:c1]), lower=True, check_finite=False)
                Bb = self._B[:n] @ beta if self.p else np.zeros(n)
                mu[c0:c1] = (H[c0:c1] @ beta if self.p else 0.0) + Vc.T @ (self._a[:n] - Bb)
                s0[c0:c1] = 1.0 - np.einsum("ij,ij->j", Vc, Vc)
            else:
                mu[c0:c1] = H[c0:c1] @ beta if self.p else 0.0
                s0[c0:c1] = 1.0
        return mu, np.sqrt(np.maximum(s0, 0.0) * self.signal_variance)

    def fantasy(self, subset: ArrayLike | None = None) -> Fantasy:
        """Start a variance-only conditioning of the grid, or of grid indices ``subset``."""
        self._require_grid()
        if subset is None:
            return Fantasy(self, self.version, self._s0.copy())
        idx = np.asarray(subset, dtype=np.intp).reshape(-1)
        assert self.grid is not None and self._V is not None
        n = self.n
        # the base rows, then room for 16 pending rows below them: one block (Fantasy.add)
        block = np.empty((n + 16, len(idx)))
        if self._V.dtype == np.float64:
            # mode clip: the indices are the grid's own, and numpy buffers a checked take into out
            np.take(self._V[:n], idx, axis=1, out=block[:n], mode="clip")
        else:
            block[:n] = self._V[:n, idx]
        return Fantasy(
            self,
            self.version,
            self._s0[idx].copy(),
            subset=idx,
            _grid=self.grid[idx],
            _Vbase=block[:n],
            _V=block[n:],
        )

    # --- hyperparameters ---------------------------------------------------------------
    def log_marginal_likelihood(self, hyper: GPHyperparameters | None = None) -> float:
        """Log marginal likelihood of the current data (mean coefficients profiled out).

        Computed on y divided by the data scale, so its value does not depend on units.
        """
        hp = hyper or self.hyper
        n = self.n
        if n == 0:
            raise DataError("the marginal likelihood needs at least one observation")
        return _lml(self._X[:n], self._y[:n] / self.scale, hp, self.mean_kind, self._origin, self._span, self.jitter)

    def fit_hyperparameters(
        self,
        *,
        rng: np.random.Generator | int | None = 0,
        restarts: int = 4,
        lengthscale_bounds: tuple[float, float] = (5e-4, 2e-2),
        signal_bounds: tuple[float, float] = (0.05, 5.0),
        noise_bounds: tuple[float, float] = (1e-3, 1.0),
        fit_noise: bool = True,
    ) -> GPHyperparameters:
        """Maximise the marginal likelihood over lengthscale, signal and noise; refactor.

        Starts from the current values and ``restarts`` log-uniform draws within the
        bounds (lengthscale in metres, the others as fractions of the data scale).
        Returns the new :class:`GPHyperparameters`, which are also applied.
        """
        from scipy.optimize import minimize

        if self.n < 3:
            raise DataError(f"fitting hyperparameters needs at least 3 observations; have {self.n}")
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        X, yn = self._X[: self.n].copy(), self._y[: self.n] / self.scale
        bounds = [tuple(np.log(lengthscale_bounds)), tuple(np.log(signal_bounds))]
        if fit_noise:
            bounds.append(tuple(np.log(noise_bounds)))
        ls0 = float(np.mean(self.hyper.lengthscale))

        def unpack(t: F64) -> GPHyperparameters:
            noise = math.exp(t[2]) if fit_noise else self.hyper.noise_std
            return replace(self.hyper, lengthscale=math.exp(t[0]), signal_std=math.exp(t[1]), noise_std=noise)

        def objective(t: F64) -> float:
            try:
                return -_lml(X, yn, unpack(t), self.mean_kind, self._origin, self._span, self.jitter)
            except (NumericalFailure, np.linalg.LinAlgError):
                return 1e25

        def clip(v: float, b: tuple[float, float]) -> float:
            return min(max(v, b[0]), b[1])

        start = [clip(math.log(ls0), bounds[0]), clip(math.log(self.hyper.signal_std), bounds[1])]
        if fit_noise:
            start.append(clip(math.log(max(self.hyper.noise_std, noise_bounds[0])), bounds[2]))
        starts = [np.array(start)] + [np.array([gen.uniform(*b) for b in bounds]) for _ in range(restarts)]
        best: tuple[float, F64] | None = None
        for s in starts:
            res = minimize(objective, s, method="L-BFGS-B", bounds=bounds)
            if best is None or res.fun < best[0]:
                best = (float(res.fun), np.asarray(res.x))
        assert best is not None
        hp = unpack(best[1])
        self.set_hyperparameters(hp)
        return hp


def _lml(X: F64, y: F64, hp: GPHyperparameters, mean: MeanBasis, origin: F64, span: F64, jitter: float) -> float:
    """Log marginal likelihood of y (n,) with beta at its GLS estimate."""
    n = len(y)
    r2 = max((hp.noise_std / hp.signal_std) ** 2, jitter)
    s2 = hp.signal_std**2
    K = hp.make_kernel()(X, X)
    K[np.diag_indices(n)] += r2
    K *= s2
    try:
        L = np.linalg.cholesky(K)
    except np.linalg.LinAlgError as exc:
        raise NumericalFailure("kernel matrix not positive definite") from exc
    H = _basis(X, mean, origin, span)
    resid = y
    if H.shape[1]:
        KiH = cho_solve((L, True), H)
        A = H.T @ KiH
        A[np.diag_indices(len(A))] += 1e-10
        beta = np.linalg.solve(A, KiH.T @ y)
        resid = y - H @ beta
    alpha = cho_solve((L, True), resid)
    return float(-0.5 * resid @ alpha - np.log(np.diag(L)).sum() - 0.5 * n * math.log(2 * math.pi))


def new_targets(y: ArrayLike, n: int) -> F64:
    """``y`` as the (n,) float64 values replacing a model's ``n`` told ones; ``DataError``
    when it has another length or a non-finite entry."""
    ya = np.asarray(y, dtype=np.float64).reshape(-1)
    if len(ya) != n:
        raise DataError(f"set_targets needs one value per told sample ({n}); got {len(ya)}")
    if not np.all(np.isfinite(ya)):
        i = int(np.argwhere(~np.isfinite(ya))[0, 0])
        raise DataError(f"y must be finite; y[{i}] = {ya[i]!r} (nothing was replaced)")
    return ya


def _data_points(X: ArrayLike) -> F64:
    """Training inputs as (m, 2) float64, or ``DataError`` naming the bad row."""
    try:
        return as_points(X, name="X")
    except GeometryError as exc:
        raise DataError(str(exc)) from exc


def _match_rows(A: F64, B: F64) -> NDArray[np.intp] | None:
    """Permutation ``order`` with ``B[order] == A`` exactly, or None."""
    if A.shape != B.shape:
        return None
    ka = [a.tobytes() for a in A]
    index: dict[bytes, list[int]] = {}
    for i, b in enumerate(B):
        index.setdefault(b.tobytes(), []).append(i)
    order = []
    for k in ka:
        lst = index.get(k)
        if not lst:
            return None
        order.append(lst.pop())
    return np.asarray(order, dtype=np.intp)
