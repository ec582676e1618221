"""Acquisition functions for boundary (level-set) estimation.

Each acquisition is a small frozen dataclass holding its parameters whose ``__call__``
maps the posterior on the candidate grid to a score to maximise:

    score = acq(mu, sigma, level=h, scale=s)

``mu`` and ``sigma`` are (N,) arrays (posterior mean and latent standard deviation) and
``level`` the current boundary level ``h``, all in the measurement's units; ``scale`` is
the observed measurement range (max y - min y). ``monotone_in_sigma`` says the score
never decreases when sigma grows, which lets batch selection prune candidates exactly
(:func:`palpate.planning.select_batch`). Every score is computed on ``mu / scale``
and ``sigma / scale``, so the trade-off ``gamma`` is unit-free (the thesis leaves this
normalisation implicit; SPEC.md asks for it). A constant shift of ``mu`` changes no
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
    "make_acquisition",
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
    """Probability that the sign of ``mu - h`` is wrong: ``Phi(-|mu(x) - h| / sigma(x))``.

    Where sigma is 0 the probability is 0 (or 0.5 exactly on the level).
    """

    monotone_in_sigma: ClassVar[bool] = True

    name: str = "misclassification"

    def __call__(self, mu: F64, sigma: F64, *, level: float, scale: float) -> F64:
        with np.errstate(divide="ignore", invalid="ignore"):
            z = -np.abs(mu - level) / sigma
        z = np.where(np.isnan(z), 0.0, z)
        return np.asarray(ndtr(z), dtype=np.float64)


@dataclass(frozen=True)
class Straddle:
    """Straddle (Bryan et al. 2005): ``(beta sigma(x) - |mu(x) - h|) / s``, beta = 1.96."""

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
    only for points whose interval still straddles ``h``. (The intersection of intervals
    over iterations is kept by :class:`palpate.session.Session` when this acquisition is
    used; called bare it uses the current interval.)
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


ACQUISITIONS = ("evr", "ucb", "ils-ucb", "misclassification", "straddle", "lse")


def make_acquisition(name: str, *, gamma: float = 0.5) -> Acquisition:
    """An acquisition by name (one of :data:`ACQUISITIONS`)."""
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
    raise ConfigError(f"unknown acquisition {name!r}; expected one of {', '.join(ACQUISITIONS)}")
