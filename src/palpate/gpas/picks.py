"""How a batch is scored when it is not the acquisition on the GP mean, and the kernel choice.

* :func:`batch_score`: with a trend model the acquisition scores the detrended mean; the
  first ``k_in`` picks of a batch may instead sample the estimated tumor's interior
  (``sigma * max(mu - h, 0)``, with the same variance-only updates).
* :func:`interior_count`: how many interior picks a batch gets: after the exploration
  (EVR) stages, while the plateau level is poorly determined (its fit's standard error
  above :data:`INTERIOR_ABOVE` times the fitted contrast, or no accepted fit).
  Boundary-seeking samples hug the edge, so the inner plateau is extrapolated and the
  level drifts low at high noise; a few interior samples pin it.
* :func:`select_kernel`: the candidate kernel of largest log marginal likelihood.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from palpate.errors import NumericalFailure
from palpate.gp.model import GaussianProcess
from palpate.gpas.acquisition import Acquisition
from palpate.gpas.plateau import PlateauFit
from palpate.gpas.snapshot import Level

__all__ = ["INTERIOR_ABOVE", "BatchScore", "batch_score", "interior_count", "select_kernel"]

F64 = NDArray[np.float64]

#: The plateau level's standard error, as a fraction of its contrast, above which a
#: batch samples the interior.
INTERIOR_ABOVE = 0.01


class BatchScore:
    """The greedy batch score: ``sigma * max(mean - h, 0)`` for the first ``k_in`` picks,
    then ``acq`` on ``mean`` (N,) (the level mean, detrended with a trend model).

    Called as ``score(mu, sigma)`` once per pick, in order (the ``score_fn`` of
    :func:`palpate.gpas.planning.select_batch`; ``mu`` is ignored). Every pick's score
    never decreases when sigma grows (when ``acq``'s does not), so ``select_batch`` may
    run it on pruned candidates: :meth:`pick_score` scores pick ``j`` over a subset
    without counting a pick.
    """

    def __init__(self, acq: Acquisition, mean: F64, scale: float, h: float, k_in: int) -> None:
        self.acq = acq
        self.mean = mean
        self.scale = scale
        self.h = h
        self.k_in = int(k_in)
        self.depth = np.maximum(mean - h, 0.0)
        self.monotone_in_sigma = bool(getattr(acq, "monotone_in_sigma", False))
        self._picks = 0

    def kind(self, j: int) -> int:
        """0 for an interior pick ``j`` (0-based), 1 for an acquisition pick."""
        return 0 if j < self.k_in else 1

    def pick_score(self, j: int, sigma: F64, idx: NDArray[np.intp] | None = None) -> F64:
        """Scores of pick ``j`` for ``sigma`` at grid indices ``idx`` (all when None)."""
        depth = self.depth if idx is None else self.depth[idx]
        if self.kind(j) == 0:
            return sigma * depth
        mean = self.mean if idx is None else self.mean[idx]
        return self.acq(mean, sigma, level=self.h, scale=self.scale)

    def __call__(self, _mu: F64, sigma: F64) -> F64:
        j = self._picks
        self._picks += 1
        return self.pick_score(j, sigma)


def batch_score(acq: Acquisition, mean: F64, scale: float, h: float, k_in: int) -> BatchScore:
    """The greedy batch score of :class:`BatchScore`."""
    return BatchScore(acq, mean, scale, h, k_in)


def interior_count(per_batch: int, acq: Acquisition, level: Level, *, plateau: bool) -> int:
    """Interior picks for the next batch: ``per_batch`` while a plateau level (``plateau``)
    is poorly determined, else 0 (and always 0 during exploration)."""
    if not per_batch or acq.name == "evr" or not plateau:
        return 0
    fit = level.fit
    if not isinstance(fit, PlateauFit):
        return per_batch
    return per_batch if fit.level_std > INTERIOR_ABOVE * (fit.high - fit.low) else 0


def select_kernel(gp: GaussianProcess, candidates: Sequence[str]) -> None:
    """Switch ``gp`` to the candidate kernel of largest log marginal likelihood (the other
    hyperparameters unchanged); nothing with fewer than 10 measurements."""
    if gp.n < 10:
        return
    cands = list(candidates)
    hp = gp.hyper
    lml: dict[str, float] = {}
    for k in cands:
        try:
            v = gp.log_marginal_likelihood(replace(hp, kernel=k))
        except (NumericalFailure, np.linalg.LinAlgError):
            v = -math.inf
        lml[k] = v if math.isfinite(v) else -math.inf
    best = max(cands, key=lambda k: (lml[k], -cands.index(k)))
    if not math.isfinite(lml[best]):
        return
    if best != hp.kernel:
        gp.set_hyperparameters(replace(hp, kernel=best))
