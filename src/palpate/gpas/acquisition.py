"""Acquisition functions for boundary (level-set) estimation.

Each acquisition is a small frozen dataclass holding its parameters whose ``__call__``
maps the posterior on the candidate grid to a score to maximise:

    score = acq(mu, sigma, level=h, scale=s)

``mu`` and ``sigma`` are (N,) arrays (posterior mean and latent standard deviation) and
``level`` the current boundary level ``h``, all in the measurement's units; ``scale`` is
the observed measurement range (max y - min y). ``monotone_in_sigma`` says the score
never decreases when sigma grows, which lets batch selection prune candidates exactly
(:func:`palpate.gpas.planning.select_batch`). Every score is computed on ``mu / scale``
and ``sigma / scale``, so the trade-off ``gamma`` is unit-free (the thesis leaves this
normalisation implicit). A constant shift of ``mu`` changes no
argmax, so UCB needs no offset.

References: EVR and UCB as in thesis section 3.3; ILS-UCB: Garg et al., "Tumor
localization using automated palpation with Gaussian Process Adaptive Sampling", CASE
2016; straddle: Bryan et al., "Active learning for identifying function threshold
boundaries", NIPS 2005; LSE: Gotovos et al., "Active learning for level set
estimation", IJCAI 2013.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr

from palpate.errors import ConfigError

__all__ = [
    "Acquisition",
    "EVR",
    "UCB",
    "ILSUCB",
    "MisclassificationProbability",
    "Straddle",
    "LSEAmbiguity",
    "IntersectedLSE",
    "UpdatingAcquisition",
    "Schedule",
    "make_acquisition",
    "parse_acquisition",
    "ACQUISITIONS",
]

F64 = NDArray[np.float64]


@runtime_checkable
class Acquisition(Protocol):
    """Maps mu (N,), sigma (N,), level and scale to scores (N,); larger is better."""

    @property
    def name(self) -> str: ...

    def __call__(self, mu: F64, sigma: F64, *, level: float, scale: float) -> F64: ...


def _check_gamma(gamma: float) -> None:
    if not (isinstance(gamma, int | float) and 0.0 <= gamma <= 1.0):
        raise ConfigError(f"gamma must be in [0, 1]; got {gamma!r}")


@dataclass(frozen=True)
class EVR:
    """Expected variance reduction (pure exploration): ``sigma(x) / s``."""

    monotone_in_sigma: ClassVar[bool] = True

    name: str = "evr"

    def __call__(self, mu: F64, sigma: F64, *, level: float, scale: float) -> F64:
        return sigma / scale


@dataclass(frozen=True)
class UCB:
    """Upper confidence bound: ``gamma mu(x) / s + (1 - gamma) sigma(x) / s``."""

    monotone_in_sigma: ClassVar[bool] = True

    gamma: float = 0.5
    name: str = "ucb"

    def __post_init__(self) -> None:
        _check_gamma(self.gamma)

    def __call__(self, mu: F64, sigma: F64, *, level: float, scale: float) -> F64:
        return (self.gamma * mu + (1.0 - self.gamma) * sigma) / scale


@dataclass(frozen=True)
class ILSUCB:
    """Implicit level set UCB: ``(1 - gamma) sigma(x) / s - gamma |mu(x) - h| / s``.

    High where the map is uncertain and close to the current level ``h``.
    """

    monotone_in_sigma: ClassVar[bool] = True

    gamma: float = 0.5
    name: str = "ils-ucb"

    def __post_init__(self) -> None:
        _check_gamma(self.gamma)

    def __call__(self, mu: F64, sigma: F64, *, level: float, scale: float) -> F64:
        return ((1.0 - self.gamma) * sigma - self.gamma * np.abs(mu - level)) / scale


@dataclass(frozen=True)
class MisclassificationProbability:
    """Probability that the sign of ``mu - h`` is wrong.

    ``a(x) = Phi(-|mu(x) - h| / sigma(x))``, in [0, 0.5], unit-free (no ``scale``).

    The pointwise misclassification probability of a level-set estimate under the GP
    posterior (Bect et al., "Sequential design of computer experiments for the estimation
    of a probability of failure", Statistics and Computing 22, 2012, eq. 12; Bryan et al.
    2005 use it to define the "ambiguous" set). Its sum times the cell area is the
    expected misclassified area (:func:`palpate.gpas.confidence.expected_misclassified_area`).
    Where ``sigma = 0`` the probability is 0 (or 0.5 exactly on the level). Ties on the
    contour (``mu = h``, where the value is 0.5 whatever sigma) are broken towards the
    larger ``sigma`` by adding ``1e-9 sigma / s``, so a batch does not pile up on
    already-measured points of the contour.
    """

    monotone_in_sigma: ClassVar[bool] = True

    name: str = "misclassification"

    def __call__(self, mu: F64, sigma: F64, *, level: float, scale: float) -> F64:
        with np.errstate(divide="ignore", invalid="ignore"):
            z = -np.abs(mu - level) / sigma
        z = np.where(np.isnan(z), 0.0, z)
        return np.asarray(ndtr(z), dtype=np.float64) + 1e-9 * sigma / scale


@dataclass(frozen=True)
class Straddle:
    """Straddle (Bryan et al. 2005): ``a(x) = (beta sigma(x) - |mu(x) - h|) / s``, beta = 1.96.

    Bryan, Schneider, Nichol, Miller, Genovese and Wasserman, "Active learning for
    identifying function threshold boundaries", NIPS 2005: high where the 95 % interval
    ``mu +- 1.96 sigma`` straddles ``h`` widely. ILS-UCB with ``gamma = 1 / (1 + beta)``
    is the same ranking.
    """

    monotone_in_sigma: ClassVar[bool] = True

    beta: float = 1.96
    name: str = "straddle"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.beta) and self.beta > 0):
            raise ConfigError(f"straddle beta must be > 0; got {self.beta!r}")

    def __call__(self, mu: F64, sigma: F64, *, level: float, scale: float) -> F64:
        return (self.beta * sigma - np.abs(mu - level)) / scale


@dataclass(frozen=True)
class LSEAmbiguity:
    """LSE ambiguity (Gotovos et al. 2013) on the current confidence interval.

    ``a(x) = min(u(x) - h, h - l(x)) / s`` with ``u, l = mu +- beta sigma``; positive
    only for points whose interval still straddles ``h``. This is the memoryless form;
    :class:`IntersectedLSE` keeps the intersection of the intervals over iterations, as
    the paper's algorithm does.
    """

    monotone_in_sigma: ClassVar[bool] = True

    beta: float = 3.0
    name: str = "lse"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.beta) and self.beta > 0):
            raise ConfigError(f"LSE beta must be > 0; got {self.beta!r}")

    def __call__(self, mu: F64, sigma: F64, *, level: float, scale: float) -> F64:
        upper = mu + self.beta * sigma
        lower = mu - self.beta * sigma
        return np.minimum(upper - level, level - lower) / scale


@runtime_checkable
class UpdatingAcquisition(Acquisition, Protocol):
    """An acquisition with memory: ``update`` is called once per iteration, before a batch."""

    def update(self, mu: F64, sigma: F64, *, level: float) -> None: ...

    def reset(self) -> None: ...


class IntersectedLSE:
    """Gotovos et al.'s LSE with confidence intervals intersected over iterations.

    Gotovos, Casati, Hitz and Krause, "Active learning for level set estimation", IJCAI
    2013, Algorithm 1: every point keeps ``C_t(x) = C_{t-1}(x) ∩ Q_t(x)`` with
    ``Q_t(x) = [mu_t(x) - beta sigma_t(x), mu_t(x) + beta sigma_t(x)]``; a point whose
    interval lies above ``h`` is classified inside, below ``h`` outside, and the next
    sample maximises the ambiguity

        a_t(x) = min(max C_t(x) - h, h - min C_t(x)) / s

    over the still-unclassified points (classified points score <= 0 and are chosen only
    when nothing else is left). :meth:`update` intersects the stored intervals with the
    session's current posterior once per iteration; within a batch, ``__call__``
    intersects them with the variance-only (fantasy) interval, so later picks of the same
    batch see the shrinking intervals. Where an intersection would be empty (the
    posterior moved outside the old interval, which a misspecified model can do) the
    current interval replaces it. ``beta = 3`` (the paper uses ``beta^(1/2) = 3``).

    Mutable (it holds the intervals ``lower_``, ``upper_``, each (N,)); one instance per
    session.
    """

    name = "lse-intersect"

    def __init__(self, beta: float = 3.0) -> None:
        if not (math.isfinite(beta) and beta > 0):
            raise ConfigError(f"LSE beta must be > 0; got {beta!r}")
        self.beta = float(beta)
        self.lower_: F64 | None = None
        self.upper_: F64 | None = None

    def __repr__(self) -> str:
        return f"IntersectedLSE(beta={self.beta})"

    def reset(self) -> None:
        """Forget the stored intervals."""
        self.lower_ = self.upper_ = None

    def _intersect(self, mu: F64, sigma: F64) -> tuple[F64, F64]:
        lo = mu - self.beta * sigma
        hi = mu + self.beta * sigma
        if self.lower_ is None or self.upper_ is None or self.lower_.shape != mu.shape:
            return lo, hi
        nlo = np.maximum(lo, self.lower_)
        nhi = np.minimum(hi, self.upper_)
        empty = nlo > nhi
        return np.where(empty, lo, nlo), np.where(empty, hi, nhi)

    def update(self, mu: F64, sigma: F64, *, level: float) -> None:
        """Intersect the stored intervals with ``mu +- beta sigma`` (each (N,))."""
        self.lower_, self.upper_ = self._intersect(np.asarray(mu, dtype=np.float64), np.asarray(sigma, dtype=np.float64))

    def classified(self, level: float) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """(inside, outside) masks (N,) of the points the stored intervals classify."""
        if self.lower_ is None or self.upper_ is None:
            raise ConfigError("IntersectedLSE.classified needs update() first")
        return self.lower_ > level, self.upper_ < level

    def __call__(self, mu: F64, sigma: F64, *, level: float, scale: float) -> F64:
        lo, hi = self._intersect(mu, sigma)
        return np.minimum(hi - level, level - lo) / scale


@dataclass(frozen=True)
class Schedule:
    """Acquisitions by iteration: ``stages[i] = (acquisition, n_iterations)``.

    The first stage's acquisition is used for its ``n_iterations`` adaptive iterations,
    then the next, and so on; the last stage's count is ignored (it runs to the end).
    ``Schedule(((ILSUCB(), 3), (MisclassificationProbability(), 0)))`` is ILS-UCB for
    iterations 1-3, then misclassification probability. Iteration 0 (the initial design)
    counts as none. ``name`` is ``"ils-ucb:3,misclassification"``, the form
    :func:`parse_acquisition` reads.
    """

    stages: tuple[tuple[Acquisition, int], ...]

    def __post_init__(self) -> None:
        if not self.stages:
            raise ConfigError("a Schedule needs at least one stage")
        for acq, k in self.stages:
            if not (isinstance(k, int) and k >= 0):
                raise ConfigError(f"schedule stage lengths must be integers >= 0; got {k!r} for {acq!r}")
            if isinstance(acq, Schedule):
                raise ConfigError("schedules do not nest")

    @property
    def name(self) -> str:
        parts = [f"{a.name}:{k}" for a, k in self.stages[:-1]] + [self.stages[-1][0].name]
        return ",".join(parts)

    def at(self, iteration: int) -> Acquisition:
        """The acquisition for adaptive iteration ``iteration`` (1-based)."""
        used = 0
        for acq, k in self.stages[:-1]:
            used += k
            if iteration <= used:
                return acq
        return self.stages[-1][0]

    def __call__(self, mu: F64, sigma: F64, *, level: float, scale: float) -> F64:
        """The last stage's scores (a schedule is normally used through :meth:`at`)."""
        return self.stages[-1][0](mu, sigma, level=level, scale=scale)


ACQUISITIONS = ("evr", "ucb", "ils-ucb", "misclassification", "straddle", "lse", "lse-intersect")


def make_acquisition(name: str, *, gamma: float = 0.5) -> Acquisition:
    """An acquisition by name (one of :data:`ACQUISITIONS`; ``mcp`` = misclassification)."""
    key = name.lower().replace("_", "-")
    if key == "evr":
        return EVR()
    if key == "ucb":
        return UCB(gamma)
    if key in ("ils-ucb", "ilsucb"):
        return ILSUCB(gamma)
    if key in ("misclassification", "mcp"):
        return MisclassificationProbability()
    if key == "straddle":
        return Straddle()
    if key == "lse":
        return LSEAmbiguity()
    if key in ("lse-intersect", "lse-i"):
        return IntersectedLSE()
    raise ConfigError(f"unknown acquisition {name!r}; expected one of {', '.join(ACQUISITIONS)}")


def parse_acquisition(spec: str, *, gamma: float = 0.5) -> Acquisition | Schedule:
    """An acquisition or a :class:`Schedule` from a string.

    ``"ils-ucb"`` is one acquisition; ``"ils-ucb:3,misclassification"`` is ILS-UCB for
    the first 3 adaptive iterations, then misclassification probability (any number of
    ``name:count`` stages, the last without a count). Stateful acquisitions
    (``lse-intersect``) get a fresh instance per call.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"acquisition spec must be a non-empty string; got {spec!r}")
    parts = [p.strip() for p in spec.split(",")]
    if len(parts) == 1 and ":" not in parts[0]:
        return make_acquisition(parts[0], gamma=gamma)
    stages: list[tuple[Acquisition, int]] = []
    for i, part in enumerate(parts):
        name, sep, count = part.partition(":")
        last = i == len(parts) - 1
        if last and sep:
            raise ConfigError(f"the last stage of schedule {spec!r} runs to the end and takes no count; got {part!r}")
        if not last and not sep:
            raise ConfigError(f"stage {part!r} of schedule {spec!r} needs a count, as in 'ils-ucb:3'")
        try:
            k = int(count) if sep else 0
        except ValueError:
            raise ConfigError(f"stage count in {part!r} of schedule {spec!r} must be an integer") from None
        stages.append((make_acquisition(name, gamma=gamma), k))
    return Schedule(tuple(stages))
