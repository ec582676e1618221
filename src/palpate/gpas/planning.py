"""Choosing where to palpate next and in which order.

* :func:`select_batch`: the thesis's greedy batch rule. Pick the best candidate, condition
  the GP's *variance* on a hypothetical measurement there (the mean is unchanged, because
  the posterior variance depends only on where samples are), pick the next, and so on.
* :func:`plan_tour`: an open path through the batch from the probe's current position,
  found with ``fast-tsp`` (exact up to 20 nodes).

Rasters, sampled paths and path lengths live in :mod:`palpate.paths`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError, NumericalFailure
from palpate.geometry import as_points
from palpate.gp.protocol import GridModel, VarianceFantasy
from palpate.gpas.acquisition import Acquisition
from palpate.paths import path_length

__all__ = [
    "Batch",
    "Tour",
    "select_batch",
    "plan_tour",
    "nearest_neighbour_tour",
    "safe_argmax",
]

F64 = NDArray[np.float64]

#: Growth per round of the leading run of candidates a lazy model brings up to date.
WIDEN = 1.5


def safe_argmax(scores: F64, allowed: NDArray[np.bool_] | None = None) -> int:
    """Index of the largest finite score among ``allowed`` entries.

    Never returns the index of a NaN (``np.argmax`` does: ``argmax([1, nan, 3]) == 1``);
    raises ``NumericalFailure`` when no finite allowed score exists.
    """
    s = scores if allowed is None else np.where(allowed, scores, -np.inf)
    i = int(np.argmax(s))
    if not math.isfinite(s[i]):
        # a NaN (argmax returns the first) or an infinite score: the careful path
        s = np.where(np.isfinite(scores), scores, -np.inf)
        if allowed is not None:
            s = np.where(allowed, s, -np.inf)
        i = int(np.argmax(s))
        if not np.isfinite(s[i]):
            raise NumericalFailure("no candidate has a finite acquisition score: refusing to choose a target")
    return i


@dataclass(frozen=True)
class Batch:
    """A batch of candidates chosen in greedy order.

    ``points`` (k, 2) metres, ``indices`` (k,) into the candidate grid, ``fantasy`` the
    variance-only conditioning on them (reused when they are measured).
    """

    points: F64
    indices: NDArray[np.intp]
    fantasy: VarianceFantasy | None


def select_batch(
    gp: GridModel,
    acquisition: Acquisition,
    level: float,
    size: int,
    *,
    allowed: NDArray[np.bool_] | None = None,
    score_fn: Callable[[F64, F64], F64] | None = None,
    pruned_candidates: int = 2000,
) -> Batch:
    """Greedy batch of ``size`` distinct grid candidates with variance-only updates.

    ``allowed`` (N,) masks candidates that may be chosen (e.g. not chosen before).
    ``score_fn(mu, sigma)`` overrides ``acquisition`` when given. Raises ``ConfigError``
    when ``size`` exceeds the number of allowed candidates.

    For an acquisition that never decreases when sigma grows (``monotone_in_sigma``:
    every one in :mod:`palpate.gpas.acquisition`), the variance updates run on the
    ``pruned_candidates`` best candidates only: conditioning only shrinks sigma, so a
    candidate's score before the batch bounds its score during it, and a pick whose
    exact score beats the best bound outside the subset is the global greedy pick. The
    batch is then the same as the full computation's, at a fraction of its memory
    traffic; when the bound check fails it falls back to the full grid.
    """
    if gp.grid is None:
        raise ConfigError("select_batch needs a GP with a candidate grid")
    N = gp.n_grid
    if not (isinstance(size, int | np.integer) and size >= 1):
        raise ConfigError(f"batch size must be an integer >= 1; got {size!r}")
    mask = np.ones(N, dtype=bool) if allowed is None else allowed.copy()
    if size > int(mask.sum()):
        raise ConfigError(f"batch size {size} exceeds the {int(mask.sum())} candidates that may still be chosen")
    mu = gp.grid_mean
    scale = gp.scale
    if score_fn is not None and getattr(score_fn, "monotone_in_sigma", False) and hasattr(score_fn, "pick_score"):
        m = max(pruned_candidates, 4 * size)
        uppers: list[F64] | None = None
        while 4 * m < N:
            batch, uppers = _select_pruned_picks(gp, score_fn, size, mask, m, uppers)  # type: ignore[arg-type]
            if batch is not None:
                return batch
            m *= 4
    if score_fn is None and getattr(acquisition, "monotone_in_sigma", False):
        m = max(pruned_candidates, 4 * size)
        upper: F64 | None = None
        while 4 * m < N:
            batch, upper = _select_pruned(gp, acquisition, level, size, mask, mu, scale, m, upper)
            if batch is not None:
                return batch
            m *= 4
    fantasy = gp.fantasy()
    chosen: list[int] = []
    for _ in range(size):
        sigma = np.sqrt(fantasy.variance)
        scores = score_fn(mu, sigma) if score_fn else acquisition(mu, sigma, level=level, scale=scale)
        i = safe_argmax(scores, mask)
        chosen.append(i)
        mask[i] = False
        fantasy.add(gp.grid[i])
    idx = np.asarray(chosen, dtype=np.intp)
    return Batch(points=np.asarray(gp.grid[idx]), indices=idx, fantasy=fantasy)


def _select_pruned(
    gp: GridModel,
    acquisition: Acquisition,
    level: float,
    size: int,
    mask: NDArray[np.bool_],
    mu: F64,
    scale: float,
    m: int,
    upper: F64 | None,
) -> tuple[Batch | None, F64]:
    """Greedy batch over the top-``m`` candidates by their pre-batch score (or None),
    and the pre-batch scores (reused by a retry with a larger ``m``)."""
    uppers, parts = _current_bounds(
        gp, lambda sigma: [acquisition(mu, sigma, level=level, scale=scale)], mask, m,
        None if upper is None else [upper])
    upper, part = uppers[0], parts[0]
    # in grid order (the gathers of its grid rows run along memory; ties resolve as on the
    # full grid); the best bound outside it is the partition's pivot, entry m
    top = np.sort(part[:m])
    threshold = float(upper[part[m]])
    best = float(upper[top].max())
    if best - threshold <= 1e-6 * abs(best):
        return None, upper  # the subset's bounds barely beat the rest's (a flat prior): widen at once
    fantasy = gp.fantasy(subset=top)
    mu_s = mu[top]
    sub_mask = mask[top].copy()
    chosen: list[int] = []
    for _ in range(size):
        scores = acquisition(mu_s, np.sqrt(fantasy.variance), level=level, scale=scale)
        try:
            i = safe_argmax(scores, sub_mask)
        except NumericalFailure:
            return None, upper
        if scores[i] < threshold:
            return None, upper  # a candidate outside the subset might win: widen it
        chosen.append(i)
        sub_mask[i] = False
        _add_candidate(fantasy, gp, top, i)
    idx = top[np.asarray(chosen, dtype=np.intp)]
    return Batch(points=np.asarray(gp.grid[idx]), indices=idx, fantasy=None), upper  # type: ignore[index]


def _add_candidate(fantasy: VarianceFantasy, gp: GridModel, top: NDArray[np.intp], i: int) -> None:
    """Condition ``fantasy`` (made with ``subset=top``) on its ``i``-th candidate (by
    position where the fantasy supports it: no lookup of the point)."""
    add = getattr(fantasy, "add_candidate", None)
    if add is not None:
        add(i)
    else:
        fantasy.add(gp.grid[top[i]])  # type: ignore[index]


def _current_bounds(
    gp: GridModel,
    scores_of: Callable[[F64], list[F64]],
    mask: NDArray[np.bool_],
    m: int,
    given: list[F64] | None,
) -> tuple[list[F64], list[NDArray[np.intp]]]:
    """Each kind's pre-batch scores (N,) over the allowed candidates (-inf elsewhere), and
    their partitions about entry ``m`` (``part[:m]`` the ``m`` best, ``part[m]`` the next).

    ``scores_of(sigma)`` gives every kind's scores for the grid's sigma. With a model
    whose grid columns are brought up to date on demand (``columns_deferred``, with
    ``grid_variance_bound``, ``columns_current`` and ``refresh_columns``), sigma starts from the bound of each column's variance (over the
    rows it holds), so a stale column's score bounds its current one; the columns among
    the ``m + 1`` best of some kind and the best outside the union of the kinds' ``m``
    best are brought up to date, and the scores recomputed, until all of them are current.
    The subset, its pivots and the best bound outside it are then those of the current
    scores, as without lazy columns; every other entry bounds its current score."""
    lazy = bool(getattr(gp, "columns_deferred", False))

    def masked(us: list[F64]) -> list[F64]:
        return [np.where(mask & np.isfinite(u), u, -np.inf) for u in us]

    if given is None:
        given = masked(scores_of(np.sqrt(gp.grid_variance_bound) if lazy else gp.grid_std))  # type: ignore[attr-defined]
    rounds = 0
    while True:
        parts = [np.argpartition(-u, m) for u in given]
        if not lazy:
            return given, parts
        current = gp.columns_current(None)  # type: ignore[attr-defined]
        need = np.zeros(len(mask), dtype=bool)
        for part in parts:
            need[part[: m + 1]] = True
        if len(parts) > 1:
            keep = np.zeros(len(mask), dtype=bool)
            for part in parts:
                keep[part[:m]] = True
            if not keep.all():
                rest = np.flatnonzero(~keep)
                for u in given:
                    need[rest[np.argmax(u[rest])]] = True
        need &= ~current
        if not need.any():
            return given, parts
        # a stale bound that does not hold up drops out and the next one comes in: bring a
        # leading run wider than m + 1 up to date, wider each round (a few rounds in all)
        width = min(len(mask) - 1, int((m + 1) * WIDEN ** (rounds + 1)))
        for u in given:
            need[np.argpartition(-u, width)[:width]] = True
        need &= ~current
        rounds += 1
        stale = np.flatnonzero(need)
        gp.refresh_columns(stale)  # type: ignore[attr-defined]
        given = masked(scores_of(np.sqrt(gp.grid_variance_bound)))  # type: ignore[attr-defined]


class PrunableScore(Protocol):
    """A per-pick batch score whose every pick's score never decreases when sigma grows
    (``monotone_in_sigma``): ``pick_score(j, sigma, idx)`` scores pick ``j`` (0-based)
    at grid indices ``idx`` (all when None), ``kind(j)`` names which of its scores pick
    ``j`` uses (picks of one kind share their pre-batch bound)."""

    monotone_in_sigma: bool

    def kind(self, j: int) -> int: ...

    def pick_score(self, j: int, sigma: F64, idx: NDArray[np.intp] | None = None) -> F64: ...


def _select_pruned_picks(
    gp: GridModel,
    score: PrunableScore,
    size: int,
    mask: NDArray[np.bool_],
    m: int,
    uppers: list[F64] | None,
) -> tuple[Batch | None, list[F64]]:
    """Greedy batch of a :class:`PrunableScore` over the union of each kind's top-``m``
    candidates by its pre-batch score (or None), and those pre-batch scores.

    The subset is in grid order and a pick must beat every bound outside it strictly,
    so ties resolve as in the full computation (the first grid index)."""
    kinds = sorted({score.kind(j) for j in range(size)})
    first = {k: next(j for j in range(size) if score.kind(j) == k) for k in kinds}
    uppers, parts = _current_bounds(gp, lambda sigma: [score.pick_score(first[k], sigma) for k in kinds], mask, m,
                                    uppers)
    keep = np.zeros(len(mask), dtype=bool)
    for part in parts:
        keep[part[:m]] = True
    top = np.flatnonzero(keep)
    rest = ~keep
    threshold = {k: float(u[rest].max()) if rest.any() else -np.inf for k, u in zip(kinds, uppers, strict=True)}
    fantasy = gp.fantasy(subset=top)
    sub_mask = mask[top].copy()
    chosen: list[int] = []
    for j in range(size):
        scores = score.pick_score(j, np.sqrt(fantasy.variance), top)
        try:
            i = safe_argmax(scores, sub_mask)
        except NumericalFailure:
            return None, uppers
        if not scores[i] > threshold[score.kind(j)]:
            return None, uppers  # a candidate outside the subset might win or tie: widen it
        chosen.append(i)
        sub_mask[i] = False
        _add_candidate(fantasy, gp, top, i)
    idx = top[np.asarray(chosen, dtype=np.intp)]
    return Batch(points=np.asarray(gp.grid[idx]), indices=idx, fantasy=None), uppers  # type: ignore[index]


@dataclass(frozen=True)
class Tour:
    """An ordered visit of a batch: ``order`` (k,) indexes the batch, ``points`` (k, 2)
    are in visiting order, ``length`` is metres from ``start`` through every point."""

    order: NDArray[np.intp]
    points: F64
    start: F64 | None
    length: float


def _int_matrix(nodes: F64) -> tuple[NDArray[np.int64], float]:
    d = np.linalg.norm(nodes[:, None, :] - nodes[None, :, :], axis=2)
    dmax = float(d.max())
    unit = dmax / 30000.0 if dmax > 0 else 1.0
    return np.rint(d / unit).astype(np.int64), unit


def plan_tour(points: ArrayLike, *, start: ArrayLike | None = None, time_budget: float = 0.1) -> Tour:
    """Shortest open path visiting every point once, starting at ``start`` if given.

    Uses ``fast_tsp.find_tour`` (exact for <= 20 nodes) on integer distances scaled so
    the largest is 30,000 (resolution: the largest distance / 30,000). An open path from
    ``start`` is a cycle through a dummy node at distance 0 from ``start`` and
    ``max + 1`` from every other node: each cycle then pays that constant once when the
    dummy sits next to ``start`` and twice otherwise, and the saving from any other
    placement is at most ``max``, so the optimum starts at ``start``.
    """
    import fast_tsp

    p = as_points(points)
    k = len(p)
    s = None if start is None else as_points(start, name="start")[0]
    if k == 0:
        return Tour(np.empty(0, dtype=np.intp), p, s, 0.0)
    if k == 1:
        return Tour(np.zeros(1, dtype=np.intp), p.copy(), s, path_length(p, start=s))
    if s is None:
        nodes = p
        D, _ = _int_matrix(nodes)
        dummy_first = True
    else:
        nodes = np.vstack([s[None, :], p])
        D, _ = _int_matrix(nodes)
        dummy_first = False
    n = len(nodes)
    big = int(D.max()) + 1
    M = np.zeros((n + 1, n + 1), dtype=np.int64)
    M[:n, :n] = D
    if dummy_first:
        # Free open path: dummy at 0 from everyone.
        pass
    else:
        M[n, 1:n] = big
        M[1:n, n] = big
    if n + 1 <= 20:
        cyc = fast_tsp.find_tour(M.tolist(), time_budget)
    else:
        cyc = fast_tsp.find_tour(M.tolist(), time_budget, stop_when_converged=True)
    cyc = list(cyc)
    j = cyc.index(n)
    seq = cyc[j + 1 :] + cyc[:j]  # the cycle opened at the dummy
    if not dummy_first:
        if seq[0] != 0:
            seq = seq[::-1]
        if seq[0] != 0:  # cannot happen for a correct solver; fall back to safety
            seq = [0] + [i for i in seq if i != 0]
        order = np.asarray([i - 1 for i in seq[1:]], dtype=np.intp)
    else:
        order = np.asarray(seq, dtype=np.intp)
    pts = p[order]
    return Tour(order, pts, s, path_length(pts, start=s))


def nearest_neighbour_tour(points: ArrayLike, *, start: ArrayLike | None = None) -> Tour:
    """Greedy nearest-neighbour open path (the baseline a tour must beat)."""
    p = as_points(points)
    s = None if start is None else as_points(start, name="start")[0]
    left = list(range(len(p)))
    cur = s if s is not None else (p[0] if len(p) else None)
    order: list[int] = []
    if s is None and left:
        order.append(left.pop(0))
    while left:
        assert cur is not None
        here = p[order[-1]] if order else cur
        dists = np.linalg.norm(p[left] - here, axis=1)
        order.append(left.pop(int(np.argmin(dists))))
    o = np.asarray(order, dtype=np.intp)
    return Tour(o, p[o], s, path_length(p[o], start=s))
