"""Level rules: how the boundary level ``h`` of ``{mu > h}`` is chosen.

A rule is called on a frozen :class:`palpate.gpas.snapshot.Posterior` and returns a
:class:`palpate.gpas.snapshot.Level` (``rule(posterior) -> Level``); it never sees the
session. Three rules:

* ``implicit`` (:class:`ImplicitLevel`): the thesis's
  ``h = min mu + alpha (max mu - min mu)`` over the grid. It has a floor (a thin
  horseshoe arm never reaches the full upper plateau of the sigmoid, so even a perfect
  map puts the boundary outward) and breaks at high noise, when the extremes of mu are
  noise.
* ``known`` (:class:`KnownLevel`): a user-given level (a calibrated probe).
* ``plateau`` (:class:`PlateauLevel`): data-driven, needing no knowledge of ``Ymin``,
  ``Ymax`` or the slope: the midpoint of a robust sigmoid fit of the values against their
  signed distance to the current boundary estimate (:mod:`palpate.gpas.plateau`).
  Starting from the implicit level, boundary -> distances -> fit -> level is iterated a
  few times. A degenerate fit (too few samples on one side, no contrast, a slope at its
  lower bound, a level outside the data) falls back to the starting level with a
  :class:`LevelFallbackWarning`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError
from palpate.geometry import Workspace, as_points
from palpate.gpas.boundary import implicit_level
from palpate.gpas.config import LevelConfig
from palpate.gpas.plateau import DegenerateFit, PlateauFit, fit_plateaus, signed_distance_to_level
from palpate.gpas.snapshot import Level, Posterior

__all__ = [
    "LEVEL_RULES",
    "LevelRule",
    "ImplicitLevel",
    "KnownLevel",
    "PlateauLevel",
    "LevelFallbackWarning",
    "make_level_rule",
]

F64 = NDArray[np.float64]

#: Names accepted by ``LevelConfig.rule``.
LEVEL_RULES = ("implicit", "known", "plateau")


class LevelFallbackWarning(UserWarning):
    """The data-driven level could not be fitted; the implicit level was used instead."""


class LevelRule(Protocol):
    """Chooses the boundary level from a posterior snapshot."""

    @property
    def name(self) -> str: ...

    def __call__(self, posterior: Posterior) -> Level: ...


@dataclass(frozen=True)
class ImplicitLevel:
    """The thesis's level: ``min mu + alpha (max mu - min mu)`` over the grid."""

    alpha: float = 0.5
    name: str = "implicit"

    def __post_init__(self) -> None:
        if not (0.0 < self.alpha < 1.0):
            raise ConfigError(f"alpha must be in (0, 1); got {self.alpha!r}")

    def __call__(self, posterior: Posterior) -> Level:
        return Level(implicit_level(posterior.mean, self.alpha))


@dataclass(frozen=True)
class KnownLevel:
    """A level given by the user (a calibrated probe), in measurement units."""

    value: float
    name: str = "known"

    def __post_init__(self) -> None:
        if not math.isfinite(self.value):
            raise ConfigError(f"known level must be finite; got {self.value!r}")

    def __call__(self, posterior: Posterior) -> Level:
        return Level(float(self.value))


class PlateauLevel:
    """The data-driven level: the midpoint of a robust sigmoid fit (see the module docstring).

    Parameters
    ----------
    alpha:
        Fraction of the implicit level the iteration starts from (and falls back to). The
        start is the implicit level of the mean clipped to the range of the samples'
        values: a smooth kernel's mean rings beyond the data where it must bend sharply,
        and the raw implicit level would then put every sample inside its contour.
    iterations:
        Boundary -> distances -> fit -> level rounds per call (stops early when the level
        moves by less than ``tol`` times the observed range).
    warm_start:
        Start each round's fit from the previous round's (the boundary moved little)
        instead of the medians of each side: the robust fits take fewer iterations and
        end at the same optimum to the fit's tolerance (a test checks the level). The
        level stays a function of the posterior alone. ``False``: every fit starts cold.
    warn:
        Emit :class:`LevelFallbackWarning` on a degenerate fit with at least
        ``min_samples`` samples (with fewer the starting level is used silently: every
        session starts that way).
    min_samples:
        Samples needed before a fit is tried.
    max_inside_fraction:
        A level whose region ``{mu > h}`` covers more of the grid than this is degenerate
        (the fit has found noise, not a stiff inclusion: the search region is assumed to
        be chosen around the tumor, with more healthy tissue than tumor).
    saturate_above, saturate_quantile, saturate_residual_tol:
        A fit whose level's standard error exceeds ``saturate_above`` times its contrast
        ``high - low`` is poorly determined (at high noise a shallow slope trades against
        an extrapolated inner plateau). It is refitted with the slope's lower bound
        raised so that the sigmoid rises from 12 % to 88 % between the boundary and the
        ``saturate_quantile`` quantile of the samples' distances (on the side where they
        reach less far): the plateaus must then be *observed* by the samples rather than
        extrapolated. The refit replaces the fit when its level is better determined and
        (with ``saturate_residual_tol``) its robust residual scale is at most
        ``1 + saturate_residual_tol`` times the plain fit's: the data cannot tell the two
        apart, so the better determined is preferred; a small tumor whose plateau is
        barely reached fits worse under the forced saturation and keeps the plain fit.
        Not applied to every fit: at low noise the adaptive samples hug the boundary, the
        quantile is a fraction of a millimetre, and forcing a saturation there would
        force a step. ``None``: off.

    The last result is cached by the posterior's version, so that asking twice for the
    level of one posterior fits (and warns) once.
    """

    name = "plateau"

    def __init__(
        self,
        *,
        alpha: float = 0.5,
        iterations: int = 3,
        tol: float = 1e-4,
        warn: bool = True,
        min_samples: int = 12,
        max_inside_fraction: float = 0.5,
        saturate_above: float | None = 0.05,
        saturate_quantile: float = 0.75,
        saturate_residual_tol: float | None = 0.05,
        warm_start: bool = True,
    ) -> None:
        if not (0.0 < alpha < 1.0):
            raise ConfigError(f"alpha must be in (0, 1); got {alpha!r}")
        if not (isinstance(iterations, int) and iterations >= 1):
            raise ConfigError(f"iterations must be an integer >= 1; got {iterations!r}")
        if not (tol >= 0 and math.isfinite(tol)):
            raise ConfigError(f"tol must be >= 0; got {tol!r}")
        if not (isinstance(min_samples, int) and min_samples >= 4):
            raise ConfigError(f"min_samples must be an integer >= 4; got {min_samples!r}")
        if not (0.0 < max_inside_fraction <= 1.0):
            raise ConfigError(f"max_inside_fraction must be in (0, 1]; got {max_inside_fraction!r}")
        if saturate_above is not None and not (saturate_above > 0 and math.isfinite(saturate_above)):
            raise ConfigError(f"saturate_above must be None or positive; got {saturate_above!r}")
        if not (0.0 < saturate_quantile < 1.0):
            raise ConfigError(f"saturate_quantile must be in (0, 1); got {saturate_quantile!r}")
        if saturate_residual_tol is not None and not (saturate_residual_tol >= 0 and math.isfinite(saturate_residual_tol)):
            raise ConfigError(f"saturate_residual_tol must be None or >= 0; got {saturate_residual_tol!r}")
        self.alpha = float(alpha)
        self.iterations = iterations
        self.tol = float(tol)
        self.warn = warn
        self.min_samples = min_samples
        self.max_inside_fraction = float(max_inside_fraction)
        self.saturate_above = None if saturate_above is None else float(saturate_above)
        self.saturate_quantile = float(saturate_quantile)
        self.saturate_residual_tol = None if saturate_residual_tol is None else float(saturate_residual_tol)
        self.warm_start = bool(warm_start)
        self._cache: tuple[int, Level] | None = None

    def __repr__(self) -> str:
        return f"PlateauLevel(alpha={self.alpha}, iterations={self.iterations})"

    def __call__(self, posterior: Posterior) -> Level:
        if self._cache is not None and self._cache[0] == posterior.version:
            return self._cache[1]
        level = self.compute(posterior.mean, posterior.workspace, posterior.X, posterior.values)
        self._cache = (posterior.version, level)
        return level

    def _fit(self, d: F64, v: F64, start: PlateauFit | None = None) -> PlateauFit:
        fit = fit_plateaus(d, v, start=start)
        if self.saturate_above is None or fit.level_std <= self.saturate_above * (fit.high - fit.low):
            return fit
        # Poorly determined: refit with the plateaus observed, keep the better determined.
        din, dout = d[d > 0], -d[d < 0]
        q = self.saturate_quantile
        reach = min(float(np.quantile(din, q)), float(np.quantile(dout, q)))
        k_min = 2.0 / max(reach, 1e-6)
        if k_min <= fit.slope:
            return fit
        try:
            refit = fit_plateaus(d, v, slope_bounds=(k_min, max(5.0e4, 2.0 * k_min)), reject_at_lower_bound=False)
        except DegenerateFit:
            return fit
        better = refit.level_std < fit.level_std
        if self.saturate_residual_tol is not None:
            better = better and refit.residual_std <= (1.0 + self.saturate_residual_tol) * fit.residual_std
        return refit if better else fit

    def compute(self, mu: ArrayLike, workspace: Workspace, X: ArrayLike, y: ArrayLike) -> Level:
        """The plateau level for grid mean ``mu`` (N,) and samples ``y`` (n,) at ``X`` (n, 2).

        Never raises for a degenerate fit (it falls back to the starting level, with the
        reason in ``Level.fallback``), only ``NoContrastError`` for a flat map.
        """
        m = np.asarray(mu, dtype=np.float64)
        P = as_points(X, name="X")
        v = np.asarray(y, dtype=np.float64).reshape(-1)
        if len(v) and np.ptp(v) > 0:
            h0 = implicit_level(np.clip(m, float(v.min()), float(v.max())), self.alpha)
        else:
            h0 = implicit_level(m, self.alpha)
        if len(v) < self.min_samples:
            return Level(h0, 0.0, None, f"{len(v)} samples < min_samples {self.min_samples}")
        h = h0
        fit: PlateauFit | None = None
        lo, hi = float(m.min()), float(m.max())
        try:
            for _ in range(self.iterations):
                d = signed_distance_to_level(P, m, workspace, h)
                if not np.all(np.isfinite(d)):
                    raise DegenerateFit(f"the mean has no contour at level {h:.4g}")
                fit = self._fit(d, v, fit if self.warm_start else None)
                if not (lo < fit.level < hi):
                    raise DegenerateFit(f"plateau midpoint {fit.level:.4g} lies outside the mean's range [{lo:.4g}, {hi:.4g}]")
                frac = float(np.mean(m > fit.level))
                if frac > self.max_inside_fraction:
                    raise DegenerateFit(
                        f"the plateau level {fit.level:.4g} puts {frac:.0%} of the region inside "
                        f"(more than max_inside_fraction {self.max_inside_fraction:.0%}): the fit found noise"
                    )
                moved = abs(fit.level - h)
                h = fit.level
                if moved <= self.tol * max(float(np.ptp(v)), 1e-300):
                    break
        except DegenerateFit as exc:
            if self.warn:
                warnings.warn(f"plateau level: {exc}; using the implicit level (alpha = {self.alpha})",
                              LevelFallbackWarning, stacklevel=3)
            return Level(h0, 0.0, None, str(exc))
        assert fit is not None
        return Level(h, fit.level_std, fit, None)


def make_level_rule(config: LevelConfig) -> LevelRule:
    """A fresh level rule for one session from its :class:`palpate.gpas.config.LevelConfig`."""
    if config.rule == "known":
        assert config.known is not None
        return KnownLevel(config.known)
    if config.rule == "plateau":
        return PlateauLevel(alpha=config.alpha)
    return ImplicitLevel(config.alpha)
