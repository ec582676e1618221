"""The model interface the planner and the session rely on.

:class:`palpate.gpas.planning.select_batch` and :class:`palpate.gpas.Session` use a GP
only through the members below, so any model offering them can be plugged in with
``Session(..., gp=model)``: the exact :class:`~palpate.gp.model.GaussianProcess` (the
reference) and the scalable :class:`~palpate.gp.local.LocalGP` both satisfy it. These
are Protocols: a test fake needs no inheritance.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.gp.model import GPHyperparameters

__all__ = ["GridModel", "VarianceFantasy"]

F64 = NDArray[np.float64]


@runtime_checkable
class VarianceFantasy(Protocol):
    """Variance-only conditioning of a model's grid on hypothetical points (mean unchanged).

    ``variance`` is the grid's latent variance (N,), y units squared, after every point
    added so far; ``add(x)`` conditions on one more noisy observation at ``x`` (2,),
    metres, and returns the fantasy.
    """

    @property
    def variance(self) -> F64: ...

    def add(self, x: ArrayLike) -> VarianceFantasy: ...


@runtime_checkable
class GridModel(Protocol):
    """A GP regression model kept up to date on a fixed candidate grid.

    Attributes
    ----------
    grid:
        Candidate points (N, 2), metres, or None for a model without a grid.
    n_grid:
        N (0 without a grid).
    n:
        Number of measurements told so far (raw samples, before any aggregation).
    X, y:
        The told measurements, (n, 2) metres and (n,) y units.
    hyper:
        The :class:`~palpate.gp.model.GPHyperparameters` in use.
    version:
        Increases whenever the data or hyperparameters change (stale fantasies refuse).
    scale:
        The data scale acquisitions divide by (the observed range of y, or 1).
    grid_mean, grid_variance, grid_std:
        Posterior mean (N,), latent variance (N,) and std (N,) on the grid.
    """

    grid: F64 | None
    hyper: GPHyperparameters
    version: int

    @property
    def n_grid(self) -> int: ...

    @property
    def n(self) -> int: ...

    @property
    def X(self) -> F64: ...

    @property
    def y(self) -> F64: ...

    @property
    def scale(self) -> float: ...

    @property
    def grid_mean(self) -> F64: ...

    @property
    def grid_variance(self) -> F64: ...

    @property
    def grid_std(self) -> F64: ...

    def add(self, X: ArrayLike, y: ArrayLike, *, fantasy: Any = None) -> GridModel:
        """Condition on ``y`` (m,) at ``X`` (m, 2) metres; ``fantasy`` may be reused."""
        ...

    def predict(self, points: ArrayLike) -> tuple[F64, F64]:
        """Posterior mean and latent std, each (m,), at ``points`` (m, 2) metres."""
        ...

    def set_targets(self, y: ArrayLike) -> GridModel:
        """Replace the told values by ``y`` (n,), in the order told (the points, and so
        the factor, unchanged)."""
        ...

    def fantasy(self, subset: ArrayLike | None = None) -> VarianceFantasy:
        """Start a variance-only conditioning of the grid, or of the grid indices ``subset``
        only (its ``variance`` then has len(subset) entries)."""
        ...

    def fit_hyperparameters(self, *, rng: np.random.Generator | int | None = 0) -> GPHyperparameters:
        """Fit and apply hyperparameters from the data told so far."""
        ...
