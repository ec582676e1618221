"""``palpate bench speed``: one trial of each method, the whole Table 3.1, process start.

Every line is a ratio measured in the same run:

* ``trial-METHOD``: one Table 3.1 trial (horseshoe, 1 % noise, 105 samples, the
  40,000-point grid), median of ``repeats`` runs on one BLAS thread, against the
  scikit-learn loop (refit ``GaussianProcessRegressor`` and predict the grid after every
  pick, ILS-UCB) and against the *floor* of that trial: its own operation counts (bytes of
  cached grid rows and kernel-table gathers read and written, kernel entries evaluated
  where a row is not a gather, counted while it runs) priced at rates measured here and
  now (a GEMV's memory bandwidth over grid rows that do not fit in cache, and each
  kernel's time per entry on the lattice). Everything else a trial does (triangular
  solves, acquisitions, contours, level fits, tours, Python) is what it costs above the
  floor.
* ``table31-W-workers``: the whole default Table 3.1 (240 trials) on W worker
  processes, workers started inside the timing, against 1 worker.
* ``table31-M1+M2``: with ``--family M1 --family M2``, the Table 3.1 of those methods
  at 10 trials per cell on 2 workers, as a cost against the default table on 2 workers.
* ``help``: ``palpate --help`` as a new process against ``python -c pass``.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["SpeedResult", "Work", "count_work", "machine_rates", "floor_seconds", "sklearn_trial", "trial_case",
           "table_case", "help_case", "speed_cases", "as_dicts"]

#: Methods timed by default: the thesis's three and the data-driven plateau methods.
METHODS = ("evr", "ucb", "ils-ucb", "plateau", "plateau-ils-ucb")


@dataclass(frozen=True)
class SpeedResult:
    """One line: ``seconds`` (median), the ``baseline_seconds`` of the same run and what
    the baseline is, ``floor_seconds`` where a floor applies (NaN otherwise)."""

    case: str
    seconds: float
    baseline_seconds: float
    baseline: str
    floor_seconds: float = math.nan
    note: str = ""
    #: the ratio shown is ``seconds / baseline_seconds`` (a cost, as for the process start)
    cost: bool = False

    @property
    def speedup(self) -> float:
        return self.baseline_seconds / self.seconds if self.seconds > 0 else math.nan

    @property
    def over_floor(self) -> float:
        return self.seconds / self.floor_seconds if self.floor_seconds > 0 else math.nan

    def line(self) -> str:
        def f(v: float, spec: str) -> str:
            return format(v, spec) if math.isfinite(v) else "-"

        ratio = self.seconds / self.baseline_seconds if self.cost and self.baseline_seconds > 0 else self.speedup
        floor = (f"  floor {f(self.floor_seconds, '.4f')} s (x{f(self.over_floor, '.2f')})"
                 if math.isfinite(self.floor_seconds) else "")
        return (f"{self.case:<22} {f(self.seconds, '8.4f')} s  {self.baseline} {f(self.baseline_seconds, '.4f')} s "
                f"(x{f(ratio, '.1f')}){floor}  {self.note}").rstrip()


@dataclass
class Work:
    """What a trial did to the grid: bytes of grid rows moved, kernel entries by kernel."""

    row_bytes: float = 0.0
    kernel_entries: dict[str, int] = field(default_factory=dict)

    def entries(self, kernel: str, k: int) -> None:
        self.kernel_entries[kernel] = self.kernel_entries.get(kernel, 0) + int(k)


@contextmanager
def count_work() -> Iterator[Work]:
    """Count the grid work of every :class:`palpate.gp.model.GaussianProcess` inside the block."""
    from palpate.gp import model

    gp_cls = model.GaussianProcess
    work = Work()
    saved = {k: getattr(gp_cls, k) for k in ("_grid_kernel", "_rows_product", "_grid_absorb", "_new_row", "fantasy")}

    def gathered(self: Any, A: Any) -> bool:
        return self._lattice is not None and self._lattice_cells(A) is not None

    def grid_kernel(self: Any, A: Any, c0: int = 0, c1: int | None = None) -> Any:
        c1 = self.n_grid if c1 is None else c1
        if gathered(self, A):  # rows gathered from the table of lattice offsets: read and write
            work.row_bytes += len(A) * (c1 - c0) * 16
        else:
            work.entries(self.kernel.name, len(A) * (c1 - c0))
        return saved["_grid_kernel"](self, A, c0, c1)

    def rows_product(self: Any, W: Any, c0: int = 0, c1: int | None = None) -> Any:
        c1 = self.n_grid if c1 is None else c1
        work.row_bytes += self.n * (c1 - c0) * self.rows_dtype.itemsize
        return saved["_rows_product"](self, W, c0, c1)

    def grid_absorb(self: Any, i0: int, Vn: Any, c0: int = 0, c1: int | None = None) -> Any:
        # the new rows are read for the mean, the trend and the variance sums, and stored
        work.row_bytes += Vn.size * (8 * (3 if self.p else 2) + self.rows_dtype.itemsize)
        return saved["_grid_absorb"](self, i0, Vn, c0, c1)

    def new_row(self: Any, x: Any, pending: Any, *, with_grid: bool, pending_V: Any = None, grid_pts: Any = None,
                Vbase: Any = None, grid_idx: Any = None) -> Any:
        if with_grid and grid_pts is not None:
            if grid_idx is not None and gathered(self, x[None, :]):
                work.row_bytes += len(grid_pts) * 16
            else:
                work.entries(self.kernel.name, len(grid_pts))
            work.row_bytes += (self.n + len(pending)) * len(grid_pts) * 8
        elif with_grid:
            work.row_bytes += len(pending) * self.n_grid * 8
        return saved["_new_row"](self, x, pending, with_grid=with_grid, pending_V=pending_V, grid_pts=grid_pts,
                                 Vbase=Vbase, grid_idx=grid_idx)

    def fantasy(self: Any, subset: Any = None) -> Any:
        if subset is not None:
            work.row_bytes += self.n * len(np.asarray(subset).reshape(-1)) * (self.rows_dtype.itemsize + 8)
        return saved["fantasy"](self, subset)

    def in_place(self: Any, n: int, m: int, Xn: Any, L12: Any, L22: Any) -> bool:
        done = saved["_add_block_in_place"](self, n, m, Xn, L12, L22)
        if done:  # rows gathered from the offset table, then the product reads the old rows
            work.row_bytes += m * self.n_grid * 16 + n * self.n_grid * self.rows_dtype.itemsize
        return bool(done)

    def candidate_row(self: Any, p: Any, j: int) -> Any:
        width, n, m = len(self.s0), self.gp.n, len(self.rows)
        if self.subset is not None:  # a gather of the offset table and one product with the block
            work.row_bytes += width * 16 + (n + m) * width * 8
        else:  # the grid kernel and the base product are counted where they run
            work.row_bytes += m * width * 8
        return saved_f["_candidate_row"](self, p, j)

    saved["_add_block_in_place"] = gp_cls._add_block_in_place
    saved_f = {"_candidate_row": model.Fantasy._candidate_row}
    for k, fn in (("_grid_kernel", grid_kernel), ("_rows_product", rows_product), ("_grid_absorb", grid_absorb),
                  ("_new_row", new_row), ("fantasy", fantasy), ("_add_block_in_place", in_place)):
        setattr(gp_cls, k, fn)
    model.Fantasy._candidate_row = candidate_row  # type: ignore[method-assign]
    try:
        yield work
    finally:
        for k, fn in saved.items():
            setattr(gp_cls, k, fn)
        model.Fantasy._candidate_row = saved_f["_candidate_row"]  # type: ignore[method-assign]


def _median_time(fn: Any, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def machine_rates(kernels: tuple[str, ...] = ("se", "matern32", "matern52"), *, repeats: int = 15) -> dict[str, float]:
    """Measured here: ``bandwidth`` (bytes/s of a GEMV over 105 x 40,000 float64 grid rows,
    33.6 MB, out of cache) and ``entry:KERNEL`` (seconds per kernel entry on the lattice)."""
    from palpate.geometry import thesis_workspace
    from palpate.gp.kernels import lattice_axes, make_kernel, on_lattice

    rng = np.random.default_rng(0)
    V = rng.standard_normal((105, 40_000))
    w = rng.standard_normal(105)
    w @ V
    t = _median_time(lambda: w @ V, repeats)
    rates = {"bandwidth": V.nbytes / t}
    ws = thesis_workspace()
    axes = lattice_axes(ws.grid)
    assert axes is not None
    A = ws.grid[rng.choice(len(ws.grid), 10, replace=False)]
    for k in kernels:
        kern = make_kernel(k, 2.5e-3)
        on_lattice(kern, A, *axes)
        rates[f"entry:{k}"] = _median_time(lambda kern=kern: on_lattice(kern, A, *axes), repeats) / (10 * len(ws.grid))
    return rates


def floor_seconds(work: Work, rates: dict[str, float]) -> float:
    """The trial's floor: its grid-row traffic at the GEMV bandwidth plus its kernel entries
    at their measured cost (everything else a trial does is counted as overhead)."""
    t = work.row_bytes / rates["bandwidth"]
    for k, n in work.kernel_entries.items():
        t += n * rates.get(f"entry:{k}", rates.get("entry:matern32", 0.0))
    return t


def sklearn_trial(spec: Any) -> tuple[float, list[NDArray[np.float64]]]:
    """The research-code baseline on ``spec`` (ILS-UCB, implicit level): refit
    scikit-learn's ``GaussianProcessRegressor`` (the same fixed kernel) and predict the
    whole grid after every pick of every batch, hallucinating the mean. Returns the
    seconds and each batch's chosen points ((batch_size, 2) m, before its tour)."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern

    from palpate.geometry import thesis_workspace
    from palpate.gpas.acquisition import ILSUCB
    from palpate.gpas.planning import plan_tour
    from palpate.tissue import SigmoidTissue
    from palpate.tissue.phantoms import phantom

    ws = thesis_workspace()
    tissue = SigmoidTissue(phantom(spec.tumor, ws), ws, noise=spec.noise, bias=spec.bias)
    cfg = spec.session_config()
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 2]))
    init = np.random.default_rng(np.random.SeedSequence([spec.seed, 1]))
    grid = ws.grid
    pos = np.array(ws.origin)
    X = plan_tour(grid[init.choice(len(grid), size=cfg.n_initial, replace=False)], start=pos).points
    pos = X[-1]
    y = tissue.measure(X, rng)
    chosen = np.zeros(len(grid), dtype=bool)
    chosen_pts: list[NDArray[np.float64]] = []
    hp = cfg.model.hyper()
    acq = ILSUCB(cfg.gamma)
    t0 = time.perf_counter()

    def fit(Xf: Any, yf: Any, scale: float) -> Any:
        s2 = (hp.signal_std * scale) ** 2
        kern = ConstantKernel(s2, "fixed") * Matern(hp.lengthscale, "fixed", nu=1.5)
        return GaussianProcessRegressor(kern, alpha=max((hp.noise_std / hp.signal_std) ** 2, 1e-8) * s2,
                                        optimizer=None).fit(Xf, yf)

    for _ in range(cfg.iterations):
        scale = float(y.max() - y.min()) or 1.0
        gp = fit(X, y, scale)
        mu = gp.predict(grid)
        level = mu.min() + cfg.level.alpha * (mu.max() - mu.min())
        Xf, yf = X.copy(), y.copy()
        batch = []
        for _ in range(cfg.batch_size):
            _, sd = gp.predict(grid, return_std=True)
            s = acq(mu, sd, level=level, scale=scale)
            s[chosen] = -np.inf
            i = int(np.argmax(s))
            chosen[i] = True
            batch.append(i)
            Xf = np.vstack([Xf, grid[i]])
            yf = np.append(yf, gp.predict(grid[i : i + 1]))
            gp = fit(Xf, yf, scale)
        pts = plan_tour(grid[batch], start=pos).points
        pos = pts[-1]
        chosen_pts.append(grid[batch])
        X = np.vstack([X, pts])
        y = np.append(y, tissue.measure(pts, rng))
    return time.perf_counter() - t0, chosen_pts


def _spec(method: str, seed: int) -> Any:
    from palpate.experiments.trial import TrialSpec

    return TrialSpec.for_method(method, tumor="horseshoe", noise=0.01, seed=seed)


def trial_case(method: str, *, seed: int, repeats: int, baseline: float, rates: dict[str, float]) -> SpeedResult:
    """One trial of ``method``: median seconds of ``repeats`` runs, its floor, the baseline."""
    from palpate.experiments.trial import run_trial

    spec = _spec(method, seed)
    with count_work() as work:
        r = run_trial(spec)
    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        run_trial(spec)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    t = float(np.median(walls))
    fl = floor_seconds(work, rates)
    entries = sum(work.kernel_entries.values())
    return SpeedResult(f"trial-{method}", t, baseline, "sklearn loop", fl,
                       f"CPU {float(np.median(cpus)):.4f} s; {r.n_measurements} samples, error {r.error_percent:.3f} %; floor = "
                       f"{work.row_bytes / 1e6:.0f} MB of grid rows at {rates['bandwidth'] / 1e9:.1f} GB/s + "
                       f"{entries / 1e6:.2f} M kernel entries")


def table_case(*, trials: int = 5, seed: int = 0, workers: tuple[int, ...] = (1, 2)) -> list[SpeedResult]:
    """The default Table 3.1 (``trials`` per cell) on each worker count, workers started
    inside the timing; ratio against the first count; the tables must be identical."""
    from threadpoolctl import threadpool_limits

    from palpate.experiments.table31 import run_table31

    out: list[SpeedResult] = []
    base_t = math.nan
    base_errors: Any = None
    for w in workers:
        t0 = time.perf_counter()
        with threadpool_limits(1):
            table = run_table31(trials=trials, seed=seed, jobs=w)
        dt = time.perf_counter() - t0
        if base_errors is None:
            base_t, base_errors = dt, table.errors
        same = table.errors == base_errors
        n = sum(len(v) for v in table.errors.values())
        out.append(SpeedResult(f"table31-{w}-workers", dt, base_t, f"{workers[0]} worker(s)", math.nan,
                               f"{n} trials, seed {seed}; table {'identical' if same else 'DIFFERENT'}"))
    return out


def family_case(methods: tuple[str, ...], *, trials: int = 10, seed: int = 0, jobs: int = 2,
                baseline: SpeedResult | None = None) -> SpeedResult:
    """Table 3.1 of ``methods`` (a family of data-driven methods) at ``trials`` per cell on
    ``jobs`` workers, as a cost against the default table's line ``baseline`` of the same
    run (its time on as many workers)."""
    from threadpoolctl import threadpool_limits

    from palpate.experiments.table31 import run_table31

    t0 = time.perf_counter()
    with threadpool_limits(1):
        table = run_table31(trials=trials, seed=seed, jobs=jobs, methods=methods)
    dt = time.perf_counter() - t0
    n = sum(len(v) for v in table.errors.values())
    base_t = baseline.seconds if baseline is not None else math.nan
    return SpeedResult(f"table31-{'+'.join(methods)}", dt, base_t, f"default table, {jobs} worker(s)", math.nan,
                       f"{n} trials ({trials} per cell), seed {seed}", cost=True)


def help_case(*, repeats: int = 7) -> SpeedResult:
    """``palpate --help`` in a new process against ``python -c pass`` (medians, interleaved)."""
    a: list[float] = []
    b: list[float] = []
    for _ in range(repeats):
        for cmd, acc in (([sys.executable, "-m", "palpate", "--help"], a), ([sys.executable, "-c", "pass"], b)):
            t0 = time.perf_counter()
            subprocess.run(cmd, capture_output=True, check=True)
            acc.append(time.perf_counter() - t0)
    return SpeedResult("help", float(np.median(a)), float(np.median(b)), "python -c pass", math.nan,
                       f"median of {repeats}, new processes, interleaved", cost=True)


def speed_cases(*, methods: tuple[str, ...] = METHODS, seed: int = 0, repeats: int = 5, table_trials: int = 5,
                table: bool = True, baseline: bool = True, family: tuple[str, ...] = (),
                family_trials: int = 10) -> Iterator[SpeedResult]:
    """Every line of ``palpate bench speed``, as it is measured; with ``family``, the
    table of those methods at ``family_trials`` per cell on 2 workers against the default
    table on 2 workers (run here when ``table`` is False)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        rates = machine_rates()
        base = math.nan
        if baseline:
            try:
                base, _ = sklearn_trial(_spec("ils-ucb", seed))
            except ImportError:  # scikit-learn is a test dependency only
                base = math.nan
        for m in methods:
            yield trial_case(m, seed=seed, repeats=repeats, baseline=base, rates=rates)
    tables: list[SpeedResult] = []
    if table:
        for r in table_case(trials=table_trials, seed=seed):
            tables.append(r)
            yield r
    if family:
        two = [r for r in tables if r.case == "table31-2-workers"]
        default = two[0] if two else table_case(trials=table_trials, seed=seed, workers=(2,))[0]
        if not two:
            yield default
        yield family_case(family, trials=family_trials, seed=seed, jobs=2, baseline=default)
    yield help_case()


def as_dicts(results: list[SpeedResult]) -> list[dict[str, Any]]:
    """Results as JSON-friendly dicts (with the ratios)."""
    return [{**asdict(r), "speedup": r.speedup, "over_floor": r.over_floor} for r in results]
