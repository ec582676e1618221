"""What the level rules and the confident sets read: a frozen snapshot of the posterior.

A :class:`palpate.gpas.Session` hands its rules a :class:`Posterior` (built by
``Session.posterior()``), never itself, and a level rule returns a :class:`Level`. The
snapshot holds arrays made read-only, so a rule can neither change the session nor see
anything the snapshot does not declare.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError, DataError
from palpate.geometry import Workspace
from palpate.gp.model import GaussianProcess, GPHyperparameters, MeanBasis
from palpate.gp.protocol import GridModel

__all__ = ["Posterior", "Level", "StalePosterior"]

F64 = NDArray[np.float64]


class StalePosterior(DataError):
    """A posterior snapshot was asked for its model after the model was told more."""


def _frozen(a: ArrayLike, shape: tuple[int, ...] | None, name: str) -> F64:
    arr = np.array(a, dtype=np.float64)
    if shape is not None and arr.shape != shape:
        raise DataError(f"Posterior.{name} must have shape {shape}; got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Posterior:
    """The GP posterior at one point of a session.

    Attributes
    ----------
    mean:
        (N,) grid mean the level and the region are taken from (with a trend model, the
        detrended mean ``mu - (H beta - beta_0)``), measurement units.
    sigma, variance:
        (N,) latent posterior std and variance on the grid. A snapshot of a model whose
        grid columns are brought up to date on demand (the exact GP's lazy columns) is
        made with ``None`` for both and reads them from the model when first asked
        (:class:`StalePosterior` once the model has been told more before that).
    X:
        (n, 2) told points, metres.
    y:
        (n,) told values, as measured.
    values:
        (n,) told values detrended like ``mean`` (equal to ``y`` without a trend).
    workspace:
        The grid's workspace.
    version:
        The model's version (it changes with every tell and every change of
        hyperparameters); two snapshots of one session with the same version are equal.
    hyper:
        The model's hyperparameters (``hyper.kernel`` the kernel in use).
    mean_basis:
        The GP's mean basis (``"linear"`` with a trend).
    trend:
        Whether ``mean`` and ``values`` are detrended.
    exact:
        Whether the model is the exact GP (joint covariances and refits need it).
    """

    mean: F64
    sigma: F64
    variance: F64
    X: F64
    y: F64
    values: F64
    workspace: Workspace
    version: int
    hyper: GPHyperparameters
    mean_basis: MeanBasis = "zero"
    trend: bool = False
    exact: bool = True
    _model: GridModel | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        N = self.workspace.nx * self.workspace.ny
        object.__setattr__(self, "mean", _frozen(self.mean, (N,), "mean"))
        if self.sigma is None and self.variance is None and self._model is not None:
            # deferred: read from the model by __getattr__ when first asked
            object.__delattr__(self, "sigma")
            object.__delattr__(self, "variance")
        else:
            object.__setattr__(self, "sigma", _frozen(self.sigma, (N,), "sigma"))
            object.__setattr__(self, "variance", _frozen(self.variance, (N,), "variance"))
        X = np.array(self.X, dtype=np.float64).reshape(-1, 2)
        X.setflags(write=False)
        object.__setattr__(self, "X", X)
        n = len(X)
        object.__setattr__(self, "y", _frozen(self.y, (n,), "y"))
        object.__setattr__(self, "values", _frozen(self.values, (n,), "values"))
        if not isinstance(self.version, int):
            raise DataError(f"Posterior.version must be an integer; got {self.version!r}")

    def __getattr__(self, name: str) -> Any:
        # only called for a deferred sigma or variance (every other attribute is set)
        if name not in ("sigma", "variance") or "_model" not in self.__dict__:
            raise AttributeError(name)
        model = self.__dict__["_model"]
        if model.version != self.version:
            raise StalePosterior(f"the posterior of version {self.version} is stale (the model is at "
                                 f"{model.version}) and its {name} was not read before")
        N = self.workspace.nx * self.workspace.ny
        var = _frozen(model.grid_variance, (N,), "variance")
        object.__setattr__(self, "variance", var)
        object.__setattr__(self, "sigma", _frozen(np.sqrt(var), (N,), "sigma"))
        return self.__dict__[name]

    @property
    def n(self) -> int:
        """Number of told measurements."""
        return len(self.y)

    @property
    def kernel(self) -> str:
        """The kernel in use."""
        return self.hyper.kernel

    @property
    def lengthscale(self) -> float:
        """The largest lengthscale, metres."""
        return float(np.max(np.atleast_1d(np.asarray(self.hyper.lengthscale, dtype=np.float64))))

    def grid_covariance(self, indices: ArrayLike) -> F64:
        """Latent posterior covariance (m, m) between grid points ``indices`` (m,).

        Read from the model the snapshot was taken of; raises :class:`StalePosterior`
        once that model has been told more, and ``ConfigError`` for a model without
        joint covariances.
        """
        if self._model is None or not self.exact or not isinstance(self._model, GaussianProcess):
            raise ConfigError("joint covariances need the exact GaussianProcess")
        if self._model.version != self.version:
            raise StalePosterior(f"the posterior of version {self.version} is stale (the model is at {self._model.version})")
        return self._model.grid_covariance(indices)

    @classmethod
    def of(cls, model: GridModel, workspace: Workspace, *, trend: bool = False,
           drift: Callable[[F64], F64] | None = None) -> Posterior:
        """The snapshot of ``model`` (detrended when ``trend``; exact GP only), with
        ``drift(points (m, 2)) -> (m,)`` (a measured drift of the readings,
        :class:`palpate.gpas.tilt.Tilt`) removed from ``mean`` and ``values``."""
        exact = isinstance(model, GaussianProcess)
        mu = model.grid_mean
        y = np.array(model.y, dtype=np.float64) if model.n else np.empty(0)
        X = np.array(model.X, dtype=np.float64) if model.n else np.empty((0, 2))
        values = y
        if trend:
            if not isinstance(model, GaussianProcess):
                raise ConfigError(f"model.trend needs the exact GaussianProcess; the session uses {type(model).__name__}")
            mu = mu - (model.grid_trend() - model.beta()[0])
            if model.n:
                values = y - (model.trend(model.X) - model.beta()[0])
        if drift is not None:
            mu = mu - drift(workspace.grid)
            if model.n:
                values = values - drift(X)
        hyper: Any = getattr(model, "hyper", None)
        if not isinstance(hyper, GPHyperparameters):
            hyper = GPHyperparameters()
        basis: Any = getattr(model, "mean_kind", "zero")
        deferred = bool(getattr(model, "columns_deferred", False))
        sigma = None if deferred else model.grid_std
        variance = None if deferred else model.grid_variance
        return cls(mean=mu, sigma=sigma, variance=variance, X=X, y=y, values=values,  # type: ignore[arg-type]
                   workspace=workspace, version=int(model.version), hyper=hyper, mean_basis=basis, trend=trend,
                   exact=exact, _model=model)


@dataclass(frozen=True)
class Level:
    """A boundary level and what the rule knows about it.

    ``value``: the level ``h``, measurement units. ``std``: its standard error (``None``
    for a rule that gives none, e.g. a known level). ``fit``: the rule's fit (a
    :class:`palpate.gpas.plateau.PlateauFit`), ``None`` when it used none or fell back.
    ``fallback``: why a data-driven rule fell back to its starting level, or ``None``.
    """

    value: float
    std: float | None = None
    fit: Any | None = None
    fallback: str | None = None

    def __post_init__(self) -> None:
        if not np.isfinite(self.value):
            raise DataError(f"Level.value must be finite; got {self.value!r}")
        if self.std is not None and not (np.isfinite(self.std) and self.std >= 0):
            raise DataError(f"Level.std must be None or finite and >= 0; got {self.std!r}")
