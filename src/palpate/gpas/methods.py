"""Named methods: the thesis's three algorithms and the plateau-level methods, as presets.

A method is a :class:`palpate.gpas.config.SessionConfig` (:func:`method_config`), so every
method runs on the same protocol, seeds and simulated tissue, and a table compares them
trial by trial (common random numbers).

=====================  ========================================================================
name                   what it is
=====================  ========================================================================
``adaptive``           the default: ``plateau`` whose model (a linear trend or none; SE or
                       Matern 5/2) is chosen by evidence after every batch, whose level
                       follows a drift of the readings measured on the healthy tissue
                       (:mod:`palpate.gpas.tilt`), with the coverage rule (no stiff disk
                       of 3 mm radius left unseen with probability above 0.05,
                       :mod:`palpate.gpas.coverage`) and confident sets over the whole
                       workspace (unexplored tissue is unknown)
``ils-ucb``            the thesis: ILS-UCB, implicit level, 2.5 mm Matern 3/2 (the baseline)
``evr``, ``ucb``       the thesis's other two algorithms
``plateau``            data-driven: 2 EVR batches (exploration), then misclassification
                       probability ``Phi(-|mu - h| / sigma)``, with 2 of each batch's 10
                       points in the tumor's interior while the plateau level is poorly
                       determined; the plateau level; 3.5 mm, SE or Matern 5/2 kernel,
                       whichever has the larger marginal likelihood after each batch;
                       only regions a measurement supports are reported, and the
                       confident sets hold under that kernel and Matern 3/2 together.
                       Needs no Ymin, Ymax or slope.
``plateau-trend``      ``plateau`` with a linear trend in the GP (detrended mean)
``known-level``        ``plateau`` with the level known (a calibrated probe; 0.5 for the
                       simulator's unit range)
``plateau-ils-ucb``    ``plateau`` with ILS-UCB after the EVR batches
=====================  ========================================================================

Any acquisition name or schedule string (``"ils-ucb:3,misclassification"``) is also
accepted as a method: the thesis's protocol with that acquisition.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from types import MappingProxyType
from typing import Any, TypeVar

from palpate.errors import ConfigError
from palpate.gp.kernels import KERNELS
from palpate.gpas.acquisition import parse_acquisition
from palpate.gpas.config import CoverageConfig, LevelConfig, ModelConfig, SessionConfig

__all__ = ["Method", "Confidence", "METHODS", "DEFAULT_METHOD", "get_method", "method_config", "SIMULATOR_LEVEL"]

#: The method every command runs unless told otherwise.
DEFAULT_METHOD = "adaptive"

#: The known level of the simulated tissue: the midpoint of ``y_min = 0`` and ``y_max = 1``.
SIMULATOR_LEVEL = 0.5


@dataclass(frozen=True)
class Confidence:
    """How a method's confident sets are reported: at ``1 - delta``, over the grid points
    within ``radius`` lengthscales of the estimated boundary (``None``: the whole grid),
    confident under the session's model and each of ``kernels`` too."""

    delta: float = 0.05
    radius: float | None = 2.0
    kernels: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.delta, int | float) and 0.0 < self.delta < 0.5):
            raise ConfigError(f"delta must be in (0, 0.5); got {self.delta!r}")
        if self.radius is not None and not (isinstance(self.radius, int | float) and math.isfinite(self.radius)
                                            and self.radius > 0):
            raise ConfigError(f"confidence radius must be None or a positive number of lengthscales; got {self.radius!r}")
        if self.kernels is not None:
            object.__setattr__(self, "kernels", tuple(self.kernels))
            bad = [k for k in self.kernels if not isinstance(k, str) or k not in KERNELS]
            if bad:
                raise ConfigError(f"confidence kernels: unknown kernel(s) {bad}; expected names from {', '.join(KERNELS)}")


@dataclass(frozen=True)
class Method:
    """A named preset: its session ``config`` and its ``confidence`` reporting defaults.

    ``data_driven``: the method needs no knowledge of the tissue (a known level does).
    """

    name: str
    description: str
    config: SessionConfig = field(default_factory=SessionConfig)
    confidence: Confidence = field(default_factory=Confidence)
    data_driven: bool = True

    def __post_init__(self) -> None:
        if not self.name or not isinstance(self.name, str):
            raise ConfigError(f"a method needs a non-empty name; got {self.name!r}")
        if not isinstance(self.config, SessionConfig):
            raise ConfigError(f"method {self.name!r}: config must be a SessionConfig; got {type(self.config).__name__}")


_PLATEAU_ILS = SessionConfig(
    algorithm="evr:2,ils-ucb",
    model=ModelConfig(kernel="se", lengthscale=3.5e-3, kernel_select=("se", "matern52")),
    level=LevelConfig(rule="plateau"),
    interior_per_batch=2,
    region_needs_support=True,
)
_PLATEAU = replace(_PLATEAU_ILS, algorithm="evr:2,misclassification")
_PLATEAU_CONFIDENCE = Confidence(kernels=("matern32",))
_ADAPTIVE = replace(
    _PLATEAU,
    model=replace(_PLATEAU.model, trend_select=True),
    level=replace(_PLATEAU.level, tilt=True),
    stop=replace(_PLATEAU.stop, radius=None),
    coverage=CoverageConfig(min_radius=3e-3, bound=0.05, per_batch=5, final_batches=0, extra_batches=2),
)
#: Confident sets over the whole workspace: unexplored tissue is unknown, not outside.
_ADAPTIVE_CONFIDENCE = Confidence(radius=None, kernels=("matern32",))


METHODS: Mapping[str, Method] = MappingProxyType({
    m.name: m
    for m in (
        Method(DEFAULT_METHOD, "the default: plateau level, 2 EVR batches then misclassification probability, "
               "trend or none and SE or Matern 5/2 by evidence after each batch, the level following a measured "
               "drift, coverage of every 3 mm tumor, "
               "confident sets over the whole workspace", _ADAPTIVE, _ADAPTIVE_CONFIDENCE),
        Method("evr", "thesis: expected variance reduction (pure exploration)", SessionConfig(algorithm="evr")),
        Method("ucb", "thesis: upper confidence bound", SessionConfig(algorithm="ucb")),
        Method("ils-ucb", "thesis: ILS-UCB, implicit level, 2.5 mm Matern 3/2", SessionConfig(algorithm="ils-ucb")),
        Method("plateau", "2 EVR batches then misclassification probability (2 interior samples per batch while "
               "the level is uncertain), plateau level, 3.5 mm SE or Matern 5/2 by evidence", _PLATEAU,
               _PLATEAU_CONFIDENCE),
        Method("plateau-ils-ucb", "plateau with ILS-UCB after the EVR batches", _PLATEAU_ILS, _PLATEAU_CONFIDENCE),
        Method("plateau-trend", "plateau with a linear trend in the GP (detrended mean)",
               replace(_PLATEAU, model=replace(_PLATEAU.model, trend=True)), _PLATEAU_CONFIDENCE),
        Method("known-level", "plateau with the known level (calibrated probe)",
               replace(_PLATEAU, level=LevelConfig(rule="known", known=SIMULATOR_LEVEL)), _PLATEAU_CONFIDENCE,
               data_driven=False),
    )
})


def get_method(name: str) -> Method:
    """A preset by name, or the thesis protocol with the acquisition (or schedule) ``name``."""
    if name in METHODS:
        return METHODS[name]
    try:
        parse_acquisition(name)
    except ConfigError:
        raise ConfigError(f"unknown method {name!r}; expected one of {', '.join(METHODS)}, an acquisition or a "
                          "schedule such as 'ils-ucb:3,misclassification'") from None
    return Method(name, f"thesis protocol with acquisition {name}", SessionConfig(algorithm=name))


def method_config(name: str, base: SessionConfig | None = None) -> SessionConfig:
    """The session config of method ``name``.

    Without ``base``, the preset itself. With ``base``, ``base`` with what the preset sets
    (every field, at any depth of the tree, where the preset differs from the default
    :class:`SessionConfig`): the method on ``base``'s protocol (its batches, iterations,
    seed, stopping rules and noise).
    """
    preset = get_method(name).config
    if base is None:
        return preset
    return _overlay(base, preset, SessionConfig())


_C = TypeVar("_C")


def _overlay(base: _C, preset: _C, default: _C) -> _C:
    changes: dict[str, Any] = {}
    for f in fields(preset):  # type: ignore[arg-type]
        p, d, b = getattr(preset, f.name), getattr(default, f.name), getattr(base, f.name)
        if is_dataclass(p) and not isinstance(p, type):
            new = _overlay(b, p, d)
            if new != b:
                changes[f.name] = new
        elif p != d:
            changes[f.name] = p
    return replace(base, **changes) if changes else base  # type: ignore[type-var]
