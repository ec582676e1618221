"""Choosing the GP's mean model by evidence: a linear trend, or none.

The trend model ``y = [1, u, v] beta + f + eps`` (``u, v`` the surface coordinates
normalised to [0, 1] over the workspace) and the zero-mean model ``y = f + eps`` are
compared by their marginal likelihoods with a *proper* Gaussian prior on ``beta``
(``beta ~ N(0, diag(b0^2, b1^2, b1^2))``, in units of the observed range): the trend's
three extra parameters then pay their Occam factor, which the GP's own marginal likelihood
(``beta`` profiled out) does not. With data scaled by the observed range ``s``:

    zero:   y / s ~ N(0, K)
    trend:  y / s ~ N(0, K + H B H^T),   K = s_f^2 (K0 + r^2 I)

:func:`trend_log_bayes_factor` is ``log p(y | trend) - log p(y | zero)``;
:func:`prefer_trend` says whether it exceeds a margin (``TREND_MARGIN`` nats by default:
"strong" evidence on Jeffreys' scale, so that a session without a bias keeps the simpler
model). Once taken, the trend is kept until the evidence favours the zero-mean model
(``TREND_KEEP`` nats): a GP of a few mm lengthscale can also follow a ramp across the
workspace, so the factor for a bias as large as the signal hovers near the margin, and a
choice that flips between batches moves the level each time.

:func:`select_hyperparameters` chooses the kernel and the lengthscale among candidates by
the GP's marginal likelihood (the mean model fixed, so the profiled likelihood compares
like with like).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from palpate.errors import NumericalFailure
from palpate.gp.model import GaussianProcess, GPHyperparameters

__all__ = ["TREND_MARGIN", "TREND_KEEP", "TREND_PRIOR_STD", "trend_log_bayes_factor", "prefer_trend", "select_hyperparameters"]

F64 = NDArray[np.float64]

#: Log Bayes factor, nats, above which the trend model is preferred.
TREND_MARGIN = 3.0
#: Log Bayes factor, nats, below which a trend already chosen is dropped.
TREND_KEEP = 0.0
#: Prior std of the trend's intercept and of its slope across the workspace, in units of
#: the observed range.
TREND_PRIOR_STD = 1.0


def _log_normal(y: F64, C: F64) -> float:
    try:
        L = np.linalg.cholesky(C)
    except np.linalg.LinAlgError as exc:
        raise NumericalFailure("covariance not positive definite") from exc
    a = np.linalg.solve(L, y)
    return float(-0.5 * a @ a - np.log(np.diag(L)).sum() - 0.5 * len(y) * math.log(2 * math.pi))


def trend_log_bayes_factor(X: F64, y: F64, hyper: GPHyperparameters, bounds: tuple[float, float, float, float], *,
                           prior_std: float = TREND_PRIOR_STD) -> float:
    """``log p(y | trend) - log p(y | no trend)`` for measurements ``y`` (n,) at ``X`` (n, 2)
    metres in a workspace of ``bounds`` (x0, y0, x1, y1); ``hyper`` the GP's kernel, signal
    and noise (fractions of the observed range). 0 for fewer than 5 measurements or
    without contrast."""
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = len(y)
    rng = float(y.max() - y.min()) if n else 0.0
    if n < 5 or rng <= 0:
        return 0.0
    yn = y / rng
    r2 = max((hyper.noise_std / hyper.signal_std) ** 2, 1e-8)
    K = hyper.make_kernel()(X, X)
    K[np.diag_indices(n)] += r2
    K *= hyper.signal_std**2
    lo = np.array(bounds[:2], dtype=np.float64)
    span = np.array(bounds[2:], dtype=np.float64) - lo
    u = (X - lo) / np.where(span > 0, span, 1.0)
    H = np.column_stack([np.ones(n), u[:, 0], u[:, 1]])
    try:
        return _log_normal(yn, K + prior_std**2 * (H @ H.T)) - _log_normal(yn, K)
    except NumericalFailure:
        return 0.0


def prefer_trend(gp: GaussianProcess, bounds: tuple[float, float, float, float], *, current: bool = False,
                 margin: float = TREND_MARGIN, keep: float = TREND_KEEP) -> bool:
    """Whether to use the trend model on ``gp``'s data (its current kernel and
    hyperparameters): its log Bayes factor above ``margin`` nats, or above ``keep`` when the
    trend is the ``current`` model."""
    return trend_log_bayes_factor(gp.X, gp.y, gp.hyper, bounds) > (keep if current else margin)


def select_hyperparameters(gp: GaussianProcess, kernels: Sequence[str] | None,
                           lengthscales: Sequence[float] | None) -> None:
    """Switch ``gp`` to the (kernel, lengthscale) pair of largest log marginal likelihood
    among ``kernels`` x ``lengthscales`` (``None``: the current one; signal and noise
    unchanged); nothing with fewer than 10 measurements."""
    if gp.n < 10:
        return
    hp = gp.hyper
    ks = list(kernels) if kernels else [hp.kernel]
    ls = list(lengthscales) if lengthscales else [hp.lengthscale]
    best: tuple[float, GPHyperparameters] | None = None
    for k in ks:
        for lsc in ls:
            cand = replace(hp, kernel=k, lengthscale=lsc)
            try:
                v = gp.log_marginal_likelihood(cand)
            except (NumericalFailure, np.linalg.LinAlgError):
                continue
            if math.isfinite(v) and (best is None or v > best[0]):
                best = (v, cand)
    if best is not None and best[1] != hp:
        gp.set_hyperparameters(best[1])
