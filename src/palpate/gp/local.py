"""A scalable GP for thousands of sliding samples: binned sufficient statistics + local tiles.

Two approximations, each measured against the exact GP (``docs/performance.md``):

1. **Sufficient statistics per cell.** Samples are grouped into square cells of side
   ``cell`` (default ``lengthscale / 10``). The samples of one cell told in one call become
   one pseudo-observation at their centroid, with their mean value and noise variance
   ``s_n^2 / count`` (exact when the samples share a position; otherwise the spread of
   positions inside the cell is replaced by its centroid). Later calls append their own
   pseudo-observations; when a tile compacts (below), the rows of one cell merge into
   one at their weighted centroid, the same approximation again.
2. **Local tiles.** The candidate grid is cut into square tiles of side ``tile``; each
   tile is an exact GP on the pseudo-observations within ``margin`` of it (default 2
   lengthscales, where the Matern 3/2 correlation is 0.14 and dense data screen it
   further; on the thesis raster 3 lengthscales changed nothing measurable). Its mean and variance on its own grid points are those of that local GP.

Updates are incremental: telling samples appends rows to the Cholesky factor of each
tile they reach (O(n_t^2 m) per tile), never a refit; when a tile holds more than
``compact_ratio`` rows per distinct cell, that tile alone is refactored with its rows
merged per cell (amortised like a growing array). The grid factor rows ``V_t = L_t^-1 K(X_t, grid_t)``
are built lazily, only when a variance, a fantasy or a prediction asks for them, so
mapping a raster's mean costs one local Cholesky per tile.

Memory: the largest arrays are the per-tile factors (n_t x n_t) and grid rows
(n_t x N_t); their total is kept under ``memory_budget`` (default 512 MiB) and growing
past it raises ``NumericalFailure`` before allocating. Nothing (grid x samples) sized is
ever formed.

Supported means: ``"zero"`` (the thesis's GP) and ``"baseline"`` (a constant equal to a
low quantile of the raw readings, exactly as in :class:`~palpate.gp.model.GaussianProcess`).

The module is long on purpose: the tiles, their lazily built rows and the per-cell
statistics are one incremental state of :class:`LocalGP`, kept consistent by all of its
methods together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_triangular

from palpate.errors import ConfigError, DataError, NumericalFailure
from palpate.geometry import as_points
from palpate.gp.model import DEFAULT_MEMORY_BUDGET, GaussianProcess, GPHyperparameters, new_targets

__all__ = ["LocalGP", "LocalGPOptions", "LocalFantasy"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: Kernel blocks are evaluated in pieces of at most this many entries (8 B each).
_KERNEL_BLOCK = 2**21


@dataclass(frozen=True)
class LocalGPOptions:
    """Approximation settings of :class:`LocalGP` (lengths in metres).

    Attributes
    ----------
    cell:
        Side of the aggregation cells, metres; ``None``: ``lengthscale / 10`` (0.25 mm
        at the default 2.5 mm: within 1.5 % of the exact GP's boundary error on the
        thesis raster; 0.5 mm was off by 5.6 % at 1 % noise). For sliding sessions at
        1 sample/mm use about the sample spacing (1 mm), see :func:`palpate.gp.make_model`.
        ``0`` disables aggregation (every sample its own row).
    tile:
        Side of the prediction tiles, metres; ``None``: ``2 * lengthscale``.
    margin:
        Data within this distance of a tile condition it, metres; ``None``:
        ``2 * lengthscale`` (3 lengthscales changed the raster's boundary by < 0.01 %
        of the area).
    compact_ratio:
        Refactor a tile with its rows merged per cell once it holds more than this many
        rows per distinct cell (>= 1; ``inf`` never merges).
    """

    cell: float | None = None
    tile: float | None = None
    margin: float | None = None
    compact_ratio: float = 2.0

    def __post_init__(self) -> None:
        for name in ("cell", "tile", "margin"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"LocalGPOptions.{name} must be None or a finite length >= 0 in metres; got {v!r}")
        if self.tile is not None and self.tile <= 0:
            raise ConfigError(f"LocalGPOptions.tile must be > 0 metres; got {self.tile!r}")
        if not (isinstance(self.compact_ratio, int | float) and self.compact_ratio >= 1):
            raise ConfigError(f"LocalGPOptions.compact_ratio must be >= 1; got {self.compact_ratio!r}")

    def resolved(self, lengthscale: float) -> tuple[float, float, float]:
        """(cell, tile, margin) in metres for a kernel of this (mean) lengthscale."""
        cell = lengthscale / 10 if self.cell is None else float(self.cell)
        tile = 2 * lengthscale if self.tile is None else float(self.tile)
        margin = 2 * lengthscale if self.margin is None else float(self.margin)
        return cell, tile, margin


class _Tile:
    """An exact GP on the pseudo-observations near one tile of the grid."""

    __slots__ = ("idx", "box", "grid", "n", "X", "y", "w", "bins", "L", "a", "b", "V", "nv", "s0", "mean_cache", "src", "srow")

    def __init__(self, idx: NDArray[np.intp], box: tuple[float, float, float, float], grid: F64) -> None:
        self.idx = idx
        self.box = box
        self.grid = grid
        self.n = 0
        cap = 0
        self.X = np.empty((cap, 2))
        self.y = np.empty(cap)
        self.w = np.empty(cap)
        self.bins = np.empty(cap, dtype=np.int64)
        self.L = np.zeros((cap, cap))
        self.a = np.empty(cap)
        self.b = np.empty(cap)
        self.V = np.empty((0, len(idx)))  # allocated when a variance is first asked for
        self.nv = 0  # rows of V that are valid
        self.s0 = np.ones(len(idx))
        self.mean_cache: F64 | None = None
        # the raw samples behind each row: row ``srow[k]`` averages raw sample ``src[k]``
        self.src = np.empty(0, dtype=np.int64)
        self.srow = np.empty(0, dtype=np.int64)

    @property
    def cap(self) -> int:
        return len(self.y)

    def nbytes_for(self, cap: int, *, with_V: bool | None = None) -> int:
        """Bytes of the factor (and grid rows, if kept) at capacity ``cap``."""
        keep_V = self.V.shape[0] > 0 if with_V is None else with_V
        return 8 * (cap * cap + (cap * len(self.idx) if keep_V else 0) + 6 * cap)


@dataclass
class LocalFantasy:
    """Variance-only conditioning of a :class:`LocalGP` grid (mean unchanged).

    Created by :meth:`LocalGP.fantasy`; each :meth:`add` conditions the tiles within
    ``margin`` of the point. ``variance`` is (N,) on the grid, or (len(subset),) at the
    grid indices ``subset`` when one was given, in y units squared.
    """

    gp: LocalGP
    version: int
    s0: F64
    subset: NDArray[np.intp] | None = None
    pending: dict[int, list[tuple[F64, F64, float, F64]]] = field(default_factory=dict)
    points_: list[F64] = field(default_factory=list)
    _where: dict[int, tuple[Any, Any]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        gp = self.gp
        if self.subset is None:
            self._where = {t: (tile.idx, slice(None)) for t, tile in enumerate(gp._tiles)}
        else:
            tiles = gp._grid_tile[self.subset]
            local = gp._grid_local[self.subset]
            order = np.argsort(tiles, kind="stable")
            bounds = np.flatnonzero(np.diff(tiles[order])) + 1
            for grp in np.split(order, bounds):
                if len(grp):
                    self._where[int(tiles[grp[0]])] = (grp, local[grp])

    @property
    def points(self) -> F64:
        return np.array(self.points_).reshape(-1, 2)

    @property
    def variance(self) -> F64:
        return self.s0 * self.gp.signal_variance

    def add(self, x: ArrayLike) -> LocalFantasy:
        """Condition on a hypothetical noisy observation at ``x`` (2,), metres."""
        gp = self.gp
        if gp.version != self.version:
            raise DataError("this fantasy is stale: the GP was updated after it was made")
        p = as_points(x, name="fantasy point")[0]
        r2 = gp.jitter_used
        kern = gp.kernel
        empty = np.empty(0)
        for t in gp._tiles_near(p):
            tile = gp._tiles[t]
            n = tile.n
            pend = self.pending.setdefault(t, [])
            m = len(pend)
            lrow = np.empty(n + m)
            if n:
                k = kern(p[None, :], tile.X[:n])[0]
                lrow[:n] = solve_triangular(tile.L[:n, :n], k, lower=True, check_finite=False)
            for j, (xj, lj, dj, _) in enumerate(pend):
                kj = float(kern(p[None, :], xj[None, :])[0, 0])
                lrow[n + j] = (kj - lj[: n + j] @ lrow[: n + j]) / dj
            d2 = 1.0 + r2 - float(lrow @ lrow)
            if not d2 > 1e-14:
                raise NumericalFailure(
                    f"fantasy update failed at {p.tolist()} (pivot {d2:.3e}); try a larger noise_std or jitter"
                )
            d = math.sqrt(d2)
            where = self._where.get(t)
            if where is None:
                pend.append((p.copy(), lrow, d, empty))
                continue
            pos, loc = where
            v = kern(p[None, :], tile.grid[loc])[0]
            if n:
                v -= lrow[:n] @ tile.V[:n, loc]
            for j, (_, _, _, vj) in enumerate(pend):
                v -= lrow[n + j] * vj
            v /= d
            s = self.s0[pos] - v * v
            np.maximum(s, 0.0, out=s)
            self.s0[pos] = s
            pend.append((p.copy(), lrow, d, v))
        self.points_.append(p.copy())
        return self


class LocalGP:
    """Scalable GP regression on a candidate grid (see the module docstring).

    Parameters
    ----------
    hyper:
        :class:`~palpate.gp.model.GPHyperparameters` (kernel, lengthscale, signal and
        noise as fractions of the data scale).
    grid:
        Candidate points (N, 2), metres. Required: the tiles cut this grid.
    mean:
        ``"zero"`` or ``"baseline"`` (see :class:`~palpate.gp.model.GaussianProcess`).
    scale:
        ``"range"`` (default) or ``"absolute"``, as in the exact GP.
    options:
        :class:`LocalGPOptions` (cell, tile, margin, compaction).
    jitter:
        Floor on every row's noise-to-signal variance ratio.
    memory_budget:
        Bound on the tiles' factors and grid rows together, bytes.
    bounds:
        (xmin, ymin, xmax, ymax), metres, the cells and tiles are laid from; defaults to
        the grid's extent.
    baseline_quantile:
        Quantile of the raw readings used as the constant mean when ``mean="baseline"``.
    """

    def __init__(
        self,
        hyper: GPHyperparameters | None = None,
        *,
        grid: ArrayLike,
        mean: Literal["zero", "baseline"] = "zero",
        scale: Literal["range", "absolute"] = "range",
        options: LocalGPOptions | None = None,
        jitter: float = 1e-8,
        memory_budget: int = DEFAULT_MEMORY_BUDGET,
        bounds: tuple[float, float, float, float] | None = None,
        baseline_quantile: float = 0.1,
    ) -> None:
        if mean not in ("zero", "baseline"):
            raise ConfigError(
                f"LocalGP supports mean='zero' or 'baseline'; got {mean!r} (use the exact GaussianProcess for a GLS mean)"
            )
        if scale not in ("range", "absolute"):
            raise ConfigError(f"scale must be 'range' or 'absolute'; got {scale!r}")
        if not (jitter >= 0 and math.isfinite(jitter)):
            raise ConfigError(f"jitter must be >= 0; got {jitter!r}")
        if not (0.0 <= baseline_quantile <= 1.0):
            raise ConfigError(f"baseline_quantile must be in [0, 1]; got {baseline_quantile!r}")
        if not (isinstance(memory_budget, int) and memory_budget > 0):
            raise ConfigError(f"memory_budget must be a positive number of bytes; got {memory_budget!r}")
        self.hyper = hyper or GPHyperparameters()
        self.mean_kind = mean
        self.scale_kind = scale
        self.options = options or LocalGPOptions()
        self.jitter = float(jitter)
        self.memory_budget = int(memory_budget)
        self.baseline_quantile = float(baseline_quantile)
        self.grid: F64 | None = as_points(grid, name="grid")
        if len(self.grid) == 0:
            raise ConfigError("LocalGP needs a non-empty grid")
        if bounds is None:
            lo, hi = self.grid.min(axis=0), self.grid.max(axis=0)
        else:
            lo, hi = np.array(bounds[:2], dtype=float), np.array(bounds[2:], dtype=float)
        self._lo = lo
        self._hi = np.maximum(hi, lo + 1e-12)
        self.version = 0
        self._setup()

    # --- layout ----------------------------------------------------------------------
    def _setup(self) -> None:
        self.kernel = _FastKernel(self.hyper.make_kernel())
        ls = float(np.mean(self.hyper.lengthscale))
        self.cell, self.tile, self.margin = self.options.resolved(ls)
        span = self._hi - self._lo
        if self.cell > 0:
            self._ncell = np.maximum(np.ceil(span / self.cell).astype(np.int64), 1)
        else:
            self._ncell = np.array([0, 0], dtype=np.int64)
        self._ntile = np.maximum(np.ceil(span / self.tile).astype(np.int64), 1)
        assert self.grid is not None
        g = self.grid
        tix = self._tile_index(g)
        order = np.argsort(tix, kind="stable")
        counts = np.bincount(tix, minlength=int(self._ntile.prod()))
        starts = np.concatenate([[0], np.cumsum(counts)])
        self._tiles: list[_Tile] = []
        self._tile_ids = np.full(int(self._ntile.prod()), -1, dtype=np.int64)
        self._grid_tile = np.empty(len(g), dtype=np.intp)  # grid index -> tile, and -> index within it
        self._grid_local = np.empty(len(g), dtype=np.intp)
        nty = int(self._ntile[1])
        for slot in range(int(self._ntile.prod())):
            if counts[slot] == 0:
                continue
            idx = np.sort(order[starts[slot] : starts[slot + 1]])
            ix, iy = divmod(slot, nty)
            x0 = self._lo[0] + ix * self.tile
            y0 = self._lo[1] + iy * self.tile
            box = (x0 - self.margin, y0 - self.margin, x0 + self.tile + self.margin, y0 + self.tile + self.margin)
            self._tile_ids[slot] = len(self._tiles)
            self._grid_tile[idx] = len(self._tiles)
            self._grid_local[idx] = np.arange(len(idx))
            self._tiles.append(_Tile(idx.astype(np.intp), box, g[idx]))
        # Raw data and cells.
        self._rawX = np.empty((0, 2))
        self._rawy = np.empty(0)
        self._nraw = 0
        self._cells: set[int] = set()
        self._mean_cache: tuple[int, F64] | None = None
        self._bytes = 0

    def _tile_index(self, P: F64) -> NDArray[np.intp]:
        t = np.floor((P - self._lo) / self.tile).astype(np.int64)
        t = np.clip(t, 0, self._ntile - 1)
        return (t[:, 0] * self._ntile[1] + t[:, 1]).astype(np.intp)

    def _tiles_near(self, p: F64) -> list[int]:
        """Tiles whose extended box contains point p (2,)."""
        lo = np.floor((p - self.margin - self._lo) / self.tile).astype(np.int64)
        hi = np.floor((p + self.margin - self._lo) / self.tile).astype(np.int64)
        lo = np.clip(lo, 0, self._ntile - 1)
        hi = np.clip(hi, 0, self._ntile - 1)
        nty = int(self._ntile[1])
        out = []
        for ix in range(int(lo[0]), int(hi[0]) + 1):
            for iy in range(int(lo[1]), int(hi[1]) + 1):
                t = int(self._tile_ids[ix * nty + iy])
                if t >= 0:
                    out.append(t)
        return out

    # --- state ------------------------------------------------------------------------
    @property
    def n_grid(self) -> int:
        return 0 if self.grid is None else len(self.grid)

    @property
    def n(self) -> int:
        """Raw measurements told so far."""
        return self._nraw

    @property
    def X(self) -> F64:
        """Told measurement positions (n, 2), metres (read-only view)."""
        v = self._rawX[: self._nraw]
        v.setflags(write=False)
        return v

    @property
    def y(self) -> F64:
        """Told measurement values (n,) (read-only view)."""
        v = self._rawy[: self._nraw]
        v.setflags(write=False)
        return v

    @property
    def n_bins(self) -> int:
        """Distinct aggregation cells holding data (every sample counts as one with ``cell=0``)."""
        return len(self._cells)

    @property
    def n_tiles(self) -> int:
        return len(self._tiles)

    @property
    def tile_rows(self) -> NDArray[np.int64]:
        """Rows (pseudo-observations) in each tile's factor (n_tiles,)."""
        return np.array([t.n for t in self._tiles], dtype=np.int64)

    @property
    def nbytes(self) -> int:
        """Bytes held by the tiles' factors and grid rows."""
        return self._bytes

    @property
    def noise_ratio2(self) -> float:
        r = self.hyper.noise_std / self.hyper.signal_std
        return r * r

    @property
    def jitter_used(self) -> float:
        """Noise-to-signal variance ratio of one raw sample (floored at ``jitter``)."""
        return max(self.noise_ratio2, self.jitter)

    @property
    def scale(self) -> float:
        """Data scale: the observed range of the raw readings (1.0 before contrast)."""
        if self.scale_kind == "absolute" or self._nraw == 0:
            return 1.0
        y = self._rawy[: self._nraw]
        r = float(y.max() - y.min())
        return r if r > 0 else 1.0

    @property
    def signal_variance(self) -> float:
        return (self.hyper.signal_std * self.scale) ** 2

    def beta(self) -> float:
        """The constant mean, y units (0 for ``mean="zero"``)."""
        if self.mean_kind == "zero" or self._nraw == 0:
            return 0.0
        return float(np.quantile(self._rawy[: self._nraw], self.baseline_quantile))

    # --- adding data ------------------------------------------------------------------
    def add(self, X: ArrayLike, y: ArrayLike, *, fantasy: Any = None) -> LocalGP:
        """Condition on ``y`` (m,) at ``X`` (m, 2) metres; returns self.

        ``fantasy`` is accepted for interface compatibility and not needed (rows are
        recomputed per tile). Raises ``DataError`` and changes nothing on non-finite or
        mis-shaped input; raises ``NumericalFailure`` (changing nothing) when the tiles
        would outgrow ``memory_budget``.
        """
        try:
            Xa = as_points(X, name="X")
        except Exception as exc:  # GeometryError is a ValueError too; report as data
            raise DataError(str(exc)) from exc
        ya = np.asarray(y, dtype=np.float64).reshape(-1)
        if len(ya) != len(Xa):
            raise DataError(f"X has {len(Xa)} points but y has {len(ya)} values")
        if not np.all(np.isfinite(ya)):
            i = int(np.argwhere(~np.isfinite(ya))[0, 0])
            raise DataError(f"y must be finite; y[{i}] = {ya[i]!r} (the sample is not used)")
        if len(Xa) == 0:
            return self
        pos, val, wt, bins, inv = self._aggregate(Xa, ya)
        plan = self._plan_rows(pos)
        self._check_budget(plan)
        # Commit raw data and cells, then factor rows per tile.
        raw0 = self._nraw
        self._append_raw(Xa, ya)
        self._cells.update(bins.tolist())
        at = np.full(len(pos), -1, dtype=np.int64)
        for t, sel in plan.items():
            at[:] = -1
            at[sel] = np.arange(len(sel))
            mem = np.flatnonzero(at[inv] >= 0)
            self._tile_append(self._tiles[t], pos[sel], val[sel], wt[sel], bins[sel], (raw0 + mem, at[inv[mem]]))
        self.version += 1
        self._mean_cache = None
        return self

    def _aggregate(self, X: F64, y: F64) -> tuple[F64, F64, F64, I64, I64]:
        """Group samples by cell: rows' centroids (g, 2), mean values (g,), counts (g,),
        cell keys (g,), and the row of each sample (m,)."""
        if self.cell <= 0:
            keys = -1 - np.arange(self._nraw, self._nraw + len(X), dtype=np.int64)
            return X.copy(), y.copy(), np.ones(len(X)), keys, np.arange(len(X), dtype=np.int64)
        c = np.floor((X - self._lo) / self.cell).astype(np.int64)
        c = np.clip(c, 0, self._ncell - 1)
        key = c[:, 0] * int(self._ncell[1]) + c[:, 1]
        u, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        inv = inv.reshape(-1)
        w = cnt.astype(np.float64)
        val: F64 = np.bincount(inv, y, minlength=len(u)) / w
        sx: F64 = np.bincount(inv, X[:, 0], minlength=len(u)).astype(np.float64)
        sy: F64 = np.bincount(inv, X[:, 1], minlength=len(u)).astype(np.float64)
        cen = np.column_stack([sx / w, sy / w])
        return cen, val, w, u.astype(np.int64), inv.astype(np.int64)

    def _plan_rows(self, pos: F64) -> dict[int, NDArray[np.intp]]:
        """For each tile, the indices of ``pos`` (m, 2) inside its extended box."""
        out: dict[int, NDArray[np.intp]] = {}
        lo = np.clip(np.floor((pos - self.margin - self._lo) / self.tile).astype(np.int64), 0, self._ntile - 1)
        hi = np.clip(np.floor((pos + self.margin - self._lo) / self.tile).astype(np.int64), 0, self._ntile - 1)
        txlo, txhi = int(lo[:, 0].min()), int(hi[:, 0].max())
        tylo, tyhi = int(lo[:, 1].min()), int(hi[:, 1].max())
        nty = int(self._ntile[1])
        for ix in range(txlo, txhi + 1):
            inx = (lo[:, 0] <= ix) & (hi[:, 0] >= ix)
            if not inx.any():
                continue
            for iy in range(tylo, tyhi + 1):
                t = int(self._tile_ids[ix * nty + iy])
                if t < 0:
                    continue
                sel = np.flatnonzero(inx & (lo[:, 1] <= iy) & (hi[:, 1] >= iy))
                if len(sel):
                    out[t] = sel
        return out

    def _check_budget(self, plan: dict[int, NDArray[np.intp]]) -> None:
        extra = 0
        transient = 0  # the block update's temporaries (K22, S, L22 and K12, L12) for one tile at a time
        for t, sel in plan.items():
            tile = self._tiles[t]
            m = len(sel)
            need = tile.n + m
            if need > tile.cap:
                extra += tile.nbytes_for(_grow(tile.cap, need)) - tile.nbytes_for(tile.cap)
            transient = max(transient, 8 * (3 * m * m + 2 * tile.n * m))
        if self._bytes + extra + transient > self.memory_budget:
            worst = max(plan, key=lambda t: self._tiles[t].n + len(plan[t]))
            raise NumericalFailure(
                f"the local GP's tiles would hold {(self._bytes + extra) / 2**20:.0f} MiB, over its memory budget of "
                f"{self.memory_budget / 2**20:.0f} MiB (largest tile: {self._tiles[worst].n + len(plan[worst])} rows x "
                f"{len(self._tiles[worst].idx)} grid points); use a coarser cell, a smaller margin or tile, or raise memory_budget"
            )

    def _append_raw(self, X: F64, y: F64) -> None:
        need = self._nraw + len(X)
        if need > len(self._rawy):
            cap = _grow(len(self._rawy), need)
            rx = np.empty((cap, 2))
            rx[: self._nraw] = self._rawX[: self._nraw]
            ry = np.empty(cap)
            ry[: self._nraw] = self._rawy[: self._nraw]
            self._rawX, self._rawy = rx, ry
        self._rawX[self._nraw : need] = X
        self._rawy[self._nraw : need] = y
        self._nraw = need

    def _reserve(self, tile: _Tile, need: int) -> None:
        if need <= tile.cap:
            return
        cap = _grow(tile.cap, need)
        n = tile.n
        self._bytes += tile.nbytes_for(cap) - tile.nbytes_for(tile.cap)
        X = np.empty((cap, 2))
        X[:n] = tile.X[:n]
        y = np.empty(cap)
        y[:n] = tile.y[:n]
        w = np.empty(cap)
        w[:n] = tile.w[:n]
        bins = np.empty(cap, dtype=np.int64)
        bins[:n] = tile.bins[:n]
        L = np.zeros((cap, cap))
        L[:n, :n] = tile.L[:n, :n]
        a = np.empty(cap)
        a[:n] = tile.a[:n]
        b = np.empty(cap)
        b[:n] = tile.b[:n]
        if tile.V.shape[0]:  # grid rows exist (variance was asked for): grow them too
            V = np.empty((cap, len(tile.idx)))
            V[: tile.nv] = tile.V[: tile.nv]
            tile.V = V
        tile.X, tile.y, tile.w, tile.bins, tile.L, tile.a, tile.b = X, y, w, bins, L, a, b

    def _diag(self, w: F64) -> F64:
        return np.maximum(self.jitter_used / w, self.jitter)

    def _tile_append(self, tile: _Tile, Xn: F64, yn: F64, wn: F64, bn: I64,
                     members: tuple[I64, I64] | None = None) -> None:
        """Append rows to a tile's factor (block Cholesky update, O(n^2 m)); ``members``:
        the raw samples behind the new rows and the new row (0..m-1) each is in."""
        n, m = tile.n, len(Xn)
        self._reserve(tile, n + m)
        K22 = self.kernel(Xn, Xn)
        K22[np.diag_indices(m)] += self._diag(wn)
        if n:
            K12 = _kernel_blocks(self.kernel, tile.X[:n], Xn)
            L12 = solve_triangular(tile.L[:n, :n], K12, lower=True, check_finite=False)
            S = K22 - L12.T @ L12
        else:
            L12 = np.empty((0, m))
            S = K22
        try:
            L22 = np.linalg.cholesky(S)
        except np.linalg.LinAlgError as exc:
            raise NumericalFailure(
                f"Cholesky of {m} new rows in a tile failed (smallest diagonal {np.min(np.diag(S)):.3e}); "
                "try a larger noise_std or jitter"
            ) from exc
        sl = slice(n, n + m)
        tile.X[sl] = Xn
        tile.y[sl] = yn
        tile.w[sl] = wn
        tile.bins[sl] = bn
        tile.L[sl, :n] = L12.T
        tile.L[sl, sl] = L22
        tile.a[sl] = solve_triangular(L22, yn - L12.T @ tile.a[:n], lower=True, check_finite=False)
        tile.b[sl] = solve_triangular(L22, 1.0 - L12.T @ tile.b[:n], lower=True, check_finite=False)
        tile.n = n + m
        tile.mean_cache = None
        if members is not None:
            tile.src = np.concatenate([tile.src, members[0]])
            tile.srow = np.concatenate([tile.srow, n + members[1]])
        ratio = self.options.compact_ratio
        if math.isfinite(ratio) and tile.n >= 32:
            distinct = len(np.unique(tile.bins[: tile.n]))
            if tile.n > ratio * distinct:
                self._compact(tile)

    def _compact(self, tile: _Tile) -> None:
        """Refactor a tile with its rows merged per cell, at the cells' weighted centroids."""
        n = tile.n
        u, inv = np.unique(tile.bins[:n], return_inverse=True)
        inv = inv.reshape(-1)
        wr = tile.w[:n]
        w: F64 = np.bincount(inv, wr, minlength=len(u)).astype(np.float64)
        ys: F64 = np.bincount(inv, wr * tile.y[:n], minlength=len(u)) / w
        sx: F64 = np.bincount(inv, wr * tile.X[:n, 0], minlength=len(u)) / w
        sy: F64 = np.bincount(inv, wr * tile.X[:n, 1], minlength=len(u)) / w
        X = np.column_stack([sx, sy])
        tile.srow = inv[tile.srow].astype(np.int64)
        tile.n = 0
        tile.nv = 0
        tile.s0[:] = 1.0
        self._tile_append(tile, X, ys, w, u.astype(np.int64))

    # --- posterior ----------------------------------------------------------------------
    def _ensure_V(self, tile: _Tile) -> None:
        """Extend the tile's grid rows V = L^-1 K(X, grid) to all its rows."""
        n, nv = tile.n, tile.nv
        if nv == n:
            return
        if tile.V.shape[0] < tile.cap:
            grow = tile.nbytes_for(tile.cap, with_V=True) - tile.nbytes_for(tile.cap)
            if self._bytes + grow > self.memory_budget:
                raise NumericalFailure(
                    f"the local GP's grid rows would bring its tiles to {(self._bytes + grow) / 2**20:.0f} MiB, over its "
                    f"memory budget of {self.memory_budget / 2**20:.0f} MiB; use a coarser cell, a smaller margin or tile, "
                    "or raise memory_budget"
                )
            V = np.empty((tile.cap, len(tile.idx)))
            V[:nv] = tile.V[:nv]
            tile.V = V
            self._bytes += grow
        Kg = _kernel_blocks(self.kernel, tile.X[nv:n], tile.grid)
        if nv:
            Kg -= tile.L[nv:n, :nv] @ tile.V[:nv]
        Vn = solve_triangular(tile.L[nv:n, nv:n], Kg, lower=True, check_finite=False)
        tile.V[nv:n] = Vn
        tile.s0 -= np.einsum("ij,ij->j", Vn, Vn)
        np.maximum(tile.s0, 0.0, out=tile.s0)
        tile.nv = n

    def _tile_mean(self, tile: _Tile, beta: float) -> F64:
        """Mean on the tile's grid points: ``beta + m_a - beta m_b`` with both parts cached."""
        n = tile.n
        if n == 0:
            return np.full(len(tile.idx), beta)
        if tile.mean_cache is None:
            R = np.column_stack([tile.a[:n], tile.b[:n]])
            if tile.nv == n:
                M = tile.V[:n].T @ R
            else:
                alpha = solve_triangular(tile.L[:n, :n], R, lower=True, trans="T", check_finite=False)
                M = _kernel_blocks(self.kernel, tile.grid, tile.X[:n]) @ alpha
            tile.mean_cache = M
        M = tile.mean_cache
        if self.mean_kind == "zero":
            return M[:, 0]
        return beta + M[:, 0] - beta * M[:, 1]

    @property
    def grid_mean(self) -> F64:
        """Posterior mean (N,) on the grid, y units."""
        if self._mean_cache is not None and self._mean_cache[0] == self.version:
            return self._mean_cache[1].copy()
        beta = self.beta()
        mu = np.empty(self.n_grid)
        for tile in self._tiles:
            mu[tile.idx] = self._tile_mean(tile, beta)
        self._mean_cache = (self.version, mu)
        return mu.copy()

    def _s0(self) -> F64:
        s0 = np.empty(self.n_grid)
        for tile in self._tiles:
            self._ensure_V(tile)
            s0[tile.idx] = tile.s0
        return s0

    @property
    def grid_variance(self) -> F64:
        """Posterior latent variance (N,) on the grid, y units squared (never negative)."""
        return self._s0() * self.signal_variance

    @property
    def grid_std(self) -> F64:
        return np.sqrt(self.grid_variance)

    def predict(self, points: ArrayLike) -> tuple[F64, F64]:
        """Posterior mean and latent std, each (m,), at ``points`` (m, 2) metres.

        Each point is predicted by the tile containing it (points outside the bounds by
        the nearest tile), in chunks bounded by the kernel block size.
        """
        P = as_points(points)
        m = len(P)
        mu = np.empty(m)
        s0 = np.empty(m)
        beta = self.beta()
        tix = self._tile_index(P)
        slots = self._tile_ids[tix]
        for slot_tile in np.unique(slots):
            sel = np.flatnonzero(slots == slot_tile)
            if slot_tile < 0:  # a tile without grid points: use the nearest tile's data
                tile = self._tiles[self._nearest_tile(P[sel[0]])]
            else:
                tile = self._tiles[int(slot_tile)]
            n = tile.n
            if n == 0:
                mu[sel] = beta
                s0[sel] = 1.0
                continue
            r = tile.a[:n] - beta * tile.b[:n]
            step = max(1, _KERNEL_BLOCK // max(n, 1))
            for c0 in range(0, len(sel), step):
                part = sel[c0 : c0 + step]
                Vc = solve_triangular(tile.L[:n, :n], self.kernel(tile.X[:n], P[part]), lower=True, check_finite=False)
                mu[part] = beta + Vc.T @ r
                s0[part] = 1.0 - np.einsum("ij,ij->j", Vc, Vc)
        return mu, np.sqrt(np.maximum(s0, 0.0) * self.signal_variance)

    def _nearest_tile(self, p: F64) -> int:
        centres = np.array([[(t.box[0] + t.box[2]) / 2, (t.box[1] + t.box[3]) / 2] for t in self._tiles])
        return int(np.argmin(np.sum((centres - p) ** 2, axis=1)))

    def fantasy(self, subset: ArrayLike | None = None) -> LocalFantasy:
        """Start a variance-only conditioning of the grid, or of the grid indices
        ``subset`` only (see :class:`LocalFantasy`)."""
        s0 = self._s0()
        if subset is None:
            return LocalFantasy(self, self.version, s0)
        idx = np.asarray(subset, dtype=np.intp).reshape(-1)
        return LocalFantasy(self, self.version, s0[idx].copy(), subset=idx)

    def set_targets(self, y: ArrayLike) -> LocalGP:
        """Replace the values of the told samples by ``y`` (n,), in the order they were
        told, keeping the positions, the tiles' factors and grid rows; returns self.

        Each tile row is the mean of the raw samples it holds, so its value is
        recomputed from ``y`` and the row's ``a = L^-1 y`` by one triangular solve per
        tile; the posterior equals that of a model told ``y`` in the same calls. Raises
        ``DataError`` (changing nothing) on non-finite or mis-sized ``y``.
        """
        n = self._nraw
        ya = new_targets(y, n)
        self._rawy[:n] = ya
        for tile in self._tiles:
            k = tile.n
            if k == 0:
                continue
            tile.y[:k] = np.bincount(tile.srow, ya[tile.src], minlength=k)[:k] / tile.w[:k]
            tile.a[:k] = solve_triangular(tile.L[:k, :k], tile.y[:k], lower=True, check_finite=False)
            tile.mean_cache = None
        self.version += 1
        self._mean_cache = None
        return self

    # --- hyperparameters ------------------------------------------------------------------
    def set_hyperparameters(self, hyper: GPHyperparameters) -> LocalGP:
        """Change hyperparameters and refactor every tile from the told data; returns self."""
        X, y = self._rawX[: self._nraw].copy(), self._rawy[: self._nraw].copy()
        self.hyper = hyper
        self._setup()
        self.version += 1
        if len(X):
            self.add(X, y)
        return self

    def fit_hyperparameters(self, *, rng: np.random.Generator | int | None = 0, max_points: int = 600, **kw: Any) -> GPHyperparameters:
        """Fit hyperparameters by the exact marginal likelihood on a subsample; apply them.

        Draws up to ``max_points`` of the raw samples (seeded by ``rng``), maximises the
        exact GP's marginal likelihood there (keywords as in
        :meth:`GaussianProcess.fit_hyperparameters`) and refactors every tile with the
        result (a refit: hyperparameter changes are the one non-incremental step).
        """
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        n = self._nraw
        if n < 3:
            raise DataError(f"fitting hyperparameters needs at least 3 observations; have {n}")
        idx = np.sort(gen.choice(n, size=min(n, max_points), replace=False))
        ref = GaussianProcess(self.hyper, mean="zero" if self.mean_kind == "zero" else "baseline", scale=self.scale_kind,
                              jitter=self.jitter, bounds=(*self._lo, *self._hi), baseline_quantile=self.baseline_quantile)
        ref.add(self._rawX[idx], self._rawy[idx])
        hp = ref.fit_hyperparameters(rng=gen, **kw)
        self.set_hyperparameters(hp)
        return hp


class _FastKernel:
    """The same correlation as a :class:`~palpate.gp.kernels.Matern` or squared-exponential
    kernel, evaluated with fewer temporaries (about twice as fast; equal to 1e-15)."""

    def __init__(self, kernel: Any) -> None:
        self.kernel = kernel
        self.kind = getattr(kernel, "name", "")
        ls = np.asarray(kernel.lengthscale, dtype=np.float64)
        c = {"matern12": 1.0, "matern32": math.sqrt(3.0), "matern52": math.sqrt(5.0)}.get(self.kind, 1.0)
        self.inv = c / ls

    def __call__(self, A: F64, B: F64) -> F64:
        if self.kind not in ("se", "matern12", "matern32", "matern52"):
            out: F64 = self.kernel(A, B)
            return out
        a = A * self.inv
        b = B * self.inv
        d = np.subtract.outer(a[:, 0], b[:, 0])
        np.square(d, out=d)
        e = np.subtract.outer(a[:, 1], b[:, 1])
        np.square(e, out=e)
        d += e
        if self.kind == "se":
            d *= -0.5
            return np.exp(d, out=d)
        np.sqrt(d, out=d)  # d = c r
        np.negative(d, out=e)
        np.exp(e, out=e)
        if self.kind == "matern12":
            return e
        if self.kind == "matern32":
            d += 1.0
            d *= e
            return d
        q = d * d
        q *= 1.0 / 3.0
        q += d
        q += 1.0
        q *= e
        return q


def _grow(cap: int, need: int) -> int:
    return max(need, cap + cap // 4, 16)


def _kernel_blocks(kernel: Any, A: F64, B: F64) -> F64:
    """kernel(A, B) (len(A), len(B)) evaluated in row blocks of bounded size."""
    out = np.empty((len(A), len(B)))
    step = max(1, _KERNEL_BLOCK // max(len(B), 1))
    for i in range(0, len(A), step):
        out[i : i + step] = kernel(A[i : i + step], B)
    return out
