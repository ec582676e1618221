"""A linear drift of the readings across the workspace, measured on the healthy plateau.

A probe whose readings drift across the workspace (the thesis's bias: a linear term
added to every reading) moves the true boundary's level with position: one constant
level ``h`` then puts the boundary outward on the high side and inward on the low one.
A GP trend model (``model.trend``) removes such a drift but costs the GP three
parameters, and the evidence cannot tell a drift of a tenth of the contrast from what a
GP of a few mm lengthscale absorbs anyway. This module measures the drift where it is
plain to see: on the healthy tissue far from the estimated boundary, where the plateau
fit (:mod:`palpate.gpas.plateau`) predicts a flat ``low`` (4 mm out, the thesis's sigmoid
has risen by less than 0.4 % of the contrast; a concave boundary's two sides add their
tails there).

:func:`estimate_tilt` regresses the residuals ``y_i - fit(d_i)`` of those samples on the
normalised surface coordinates ``[1, u - 1/2, v - 1/2]`` (``u, v`` in [0, 1] across the
workspace) and returns the drift (the current one plus the residual slope) with its
chi-square against zero slope; :class:`Tilt` is a drift the session removes from the
mean and the values the level, the region and the acquisition read (as with a trend
model's detrended mean). Only a slope significant at :data:`TILT_CHI2` is kept, so a
session on tissue without a drift keeps a constant level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError
from palpate.geometry import as_points
from palpate.gpas.plateau import PlateauFit

__all__ = ["Tilt", "TILT_CHI2", "FAR_FROM_EDGE", "estimate_tilt"]

F64 = NDArray[np.float64]

#: Chi-square (2 degrees of freedom) of the slope against zero above which a drift is
#: kept (a p-value of about 1e-4).
TILT_CHI2 = 18.0
#: Least distance, metres, from the estimated boundary of the samples the drift is
#: measured on (also at least four sigmoid widths ``4 / k``).
FAR_FROM_EDGE = 4e-3
#: Fewest healthy samples far from the boundary needed to measure a drift.
MIN_FAR_SAMPLES = 12
#: Samples whose residual exceeds this fraction of the fitted contrast (plus three robust
#: standard deviations) are left out: stiff tissue far outside the region (a tumor not yet
#: found) is not a drift.
OUTLIER_CONTRAST = 0.25


@dataclass(frozen=True)
class Tilt:
    """A linear drift ``slope[0] (u - 1/2) + slope[1] (v - 1/2)`` of the readings, in
    measurement units, ``u, v`` the surface coordinates normalised to [0, 1] over the
    workspace ``bounds`` (x0, y0, x1, y1), metres; ``chi2`` its significance."""

    slope: tuple[float, float]
    bounds: tuple[float, float, float, float]
    chi2: float = math.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "slope", tuple(float(v) for v in self.slope))
        object.__setattr__(self, "bounds", tuple(float(v) for v in self.bounds))
        if len(self.slope) != 2 or not all(math.isfinite(v) for v in self.slope):
            raise ConfigError(f"Tilt.slope must be two finite numbers; got {self.slope!r}")
        x0, y0, x1, y1 = self.bounds
        if not (x1 > x0 and y1 > y0):
            raise ConfigError(f"Tilt.bounds must be (x0, y0, x1, y1) with x1 > x0 and y1 > y0; got {self.bounds!r}")

    def __call__(self, points: ArrayLike) -> F64:
        """The drift (m,) at ``points`` (m, 2), metres."""
        p = as_points(points)
        x0, y0, x1, y1 = self.bounds
        u = (p[:, 0] - x0) / (x1 - x0) - 0.5
        v = (p[:, 1] - y0) / (y1 - y0) - 0.5
        return self.slope[0] * u + self.slope[1] * v


def estimate_tilt(
    X: ArrayLike,
    values: ArrayLike,
    distance: ArrayLike,
    fit: PlateauFit,
    bounds: tuple[float, float, float, float],
    *,
    current: Tilt | None = None,
) -> Tilt:
    """The drift of the readings, measured on the healthy samples far from the boundary.

    ``X`` (n, 2) metres and ``values`` (n,) the samples with the ``current`` drift
    already removed; ``distance`` (n,) their signed distances (metres, positive inside)
    to the boundary ``fit`` was made on. The samples outside by at least
    ``max(FAR_FROM_EDGE, 4 / fit.slope)`` have their residuals ``values - fit(distance)``
    regressed on ``[1, u - 1/2, v - 1/2]``
    (ordinary least squares, the residual variance estimated from them; residuals more
    than ``OUTLIER_CONTRAST`` of the contrast plus three robust standard deviations from
    their median are left out: a tumor not yet found); the result is
    ``current`` plus that slope, its ``chi2`` the slope's Wald statistic against zero
    (``0`` with too few samples, or without spread in ``u, v``).
    """
    P = as_points(X, name="X")
    y = np.asarray(values, dtype=np.float64).reshape(-1)
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    if not (len(P) == len(y) == len(d)):
        raise ConfigError(f"X, values and distance must have one row per sample; got {len(P)}, {len(y)}, {len(d)}")
    base = np.zeros(2) if current is None else np.array(current.slope)
    far = np.isfinite(d) & (d <= -max(FAR_FROM_EDGE, 4.0 / fit.slope))
    if int(far.sum()) < MIN_FAR_SAMPLES:
        return Tilt(tuple(base), bounds, 0.0)
    r = y[far] - fit.predict(d[far])
    # A stiff sample far outside the region is a tumor not yet found, not a drift.
    mad = float(np.median(np.abs(r - np.median(r)))) * 1.4826
    keep = np.abs(r - np.median(r)) <= OUTLIER_CONTRAST * (fit.high - fit.low) + 3.0 * mad
    if int(keep.sum()) < MIN_FAR_SAMPLES:
        return Tilt(tuple(base), bounds, 0.0)
    x0, y0, x1, y1 = bounds
    u = (P[far, 0][keep] - x0) / (x1 - x0) - 0.5
    v = (P[far, 1][keep] - y0) / (y1 - y0) - 0.5
    r = r[keep]
    H = np.column_stack([np.ones(len(r)), u, v])
    try:
        coef, *_ = np.linalg.lstsq(H, r, rcond=None)
        dof = len(r) - 3
        s2 = float(np.sum((r - H @ coef) ** 2)) / max(dof, 1)
        cov = np.linalg.inv(H.T @ H) * max(s2, 1e-300)
    except np.linalg.LinAlgError:
        return Tilt(tuple(base), bounds, 0.0)
    slope = base + coef[1:]
    try:
        chi2 = float(slope @ np.linalg.solve(cov[1:, 1:], slope))
    except np.linalg.LinAlgError:
        chi2 = 0.0
    return Tilt(tuple(slope), bounds, chi2 if math.isfinite(chi2) else 0.0)
