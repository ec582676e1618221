"""Running many independent trials: worker processes with one BLAS thread each.

Trials are independent tasks; :func:`run_trials` runs them on local processes through
joblib (loky) and yields results as they finish. Each worker limits BLAS to one thread
(threaded BLAS on a few busy cores runs slower than one thread per process: the
processes already use every core).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

from palpate.errors import ConfigError
from palpate.experiments.trial import TrialResult, TrialSpec, run_trial

__all__ = ["run_trials", "run_one_single_threaded", "schedule", "expected_cost"]


def run_one_single_threaded(spec: TrialSpec) -> TrialResult:
    """Run one trial with BLAS limited to a single thread."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return run_trial(spec)


def run_trials(
    specs: Sequence[TrialSpec],
    *,
    jobs: int = 1,
    on_result: Callable[[int, TrialResult], None] | None = None,
    backend: Any = None,
) -> list[TrialResult]:
    """Run ``specs`` and return their results in the same order.

    ``jobs`` worker processes (1 runs in this process; -1 every worker the backend has,
    e.g. all of a Dask cluster's); ``on_result(index, result)`` is
    called as each finishes (for progress bars and streaming to a results file);
    ``backend`` is a joblib backend name (e.g. ``"dask"`` inside a
    ``joblib.parallel_config(backend="dask")`` block).
    """
    if not (isinstance(jobs, int) and (jobs >= 1 or jobs == -1)):
        raise ConfigError(f"jobs must be an integer >= 1 (or -1: every worker); got {jobs!r}")
    results: list[TrialResult | None] = [None] * len(specs)
    for i, r in _iterate(specs, jobs, backend):
        results[i] = r
        if on_result is not None:
            on_result(i, r)
    return [r for r in results if r is not None]


def expected_cost(spec: TrialSpec) -> float:
    """A trial's relative running time, for scheduling (1.0: a Table 3.1 trial).

    The grid updates dominate and grow with the square of the measurements a trial
    makes; a plateau level (sigmoid fits), a kernel choice (a second factorisation) and
    a trend model each add a measured share on top.
    """
    cfg = spec.config
    n = cfg.n_initial + cfg.iterations * cfg.batch_size
    if cfg.stop.budget is not None:
        n = min(n, cfg.stop.budget)
    cost = (n / 105.0) ** 2
    if cfg.level.rule == "plateau":
        cost *= 1.3
    if cfg.model.kernel_select:
        cost *= 1.2
    if cfg.model.trend:
        cost *= 1.1
    return cost


def schedule(specs: Sequence[TrialSpec], workers: int, *, max_chunk: float = 8.0) -> list[list[int]]:
    """Chunks of indices into ``specs`` for ``workers`` processes: longest trials first,
    chunks shrinking as the work left shrinks (guided scheduling: each chunk holds about
    1/(4 workers) of the remaining expected time, at most ``max_chunk`` trials' worth,
    the last ones a single trial), so that no worker idles while another finishes a
    long tail, and results still stream back every few trials."""
    order = sorted(range(len(specs)), key=lambda i: -expected_cost(specs[i]))
    costs = [expected_cost(specs[i]) for i in order]
    left = sum(costs)
    chunks: list[list[int]] = []
    j = 0
    w = max(1, workers)
    while j < len(order):
        target = min(left / (4 * w), max_chunk)
        chunk = [order[j]]
        acc = costs[j]
        j += 1
        while j < len(order) and acc + costs[j] <= target:
            chunk.append(order[j])
            acc += costs[j]
            j += 1
        left -= acc
        chunks.append(chunk)
    return chunks


def _iterate(specs: Sequence[TrialSpec], jobs: int, backend: Any) -> Iterator[tuple[int, TrialResult]]:
    if jobs == 1 and backend is None:
        for i, s in enumerate(specs):
            yield i, run_one_single_threaded(s)
        return
    from joblib import Parallel, delayed

    if backend == "dask":
        # joblib 1.6 turns Parallel(backend="dask")'s nesting_level into a Dask submit
        # keyword (TypeError in Batch.__call__); the backend set by the enclosing
        # parallel_config(backend="dask") is used as is when backend is left unset.
        par = Parallel(n_jobs=jobs, return_as="generator_unordered", batch_size=1)
        workers = max(jobs, 2)
    else:
        par = Parallel(n_jobs=jobs, backend=backend, return_as="generator_unordered", batch_size=1,
                       inner_max_num_threads=1 if backend in (None, "loky") else None)
        import os

        workers = jobs if jobs >= 1 else (os.cpu_count() or 1)
    chunks = schedule(specs, workers)
    for done in par(delayed(_run_chunk)([(i, specs[i]) for i in c]) for c in chunks):
        yield from done


_BLAS_LIMIT: Any = None


def _run_chunk(items: list[tuple[int, TrialSpec]]) -> list[tuple[int, TrialResult]]:
    """Run a chunk of trials in a worker, BLAS limited to one thread once per process."""
    global _BLAS_LIMIT
    if _BLAS_LIMIT is None:
        from threadpoolctl import threadpool_limits

        _BLAS_LIMIT = threadpool_limits(1)
    return [(i, run_trial(s)) for i, s in items]
