"""The plateau fit: a sigmoid of the samples' signed distance to a boundary estimate.

The observed values are fitted, by robust least squares, with

    y_i ~ low + (high - low) / (1 + exp(-k (d_i - d0))),

``d_i`` the signed distance of sample ``i`` to the contour ``{mu = h}`` (positive inside).
This is eq. 3.4 of the thesis with the signed distance to the *estimated* boundary
standing in for the true one; where the estimate is right, the fit recovers ``Ymin`` and
``Ymax`` and the midpoint ``(low + high) / 2`` is the true 50 % level. (Otsu's threshold
or a two-component mixture on y fail here: samples that concentrate on the boundary pull
both class means inward.) :class:`palpate.gpas.levels.PlateauLevel` iterates boundary ->
distances -> fit -> level.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import contourpy
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.special import expit
from shapely.geometry import MultiLineString
from shapely.geometry.base import BaseGeometry

from palpate.errors import ConfigError, DataError
from palpate.geometry import Workspace, as_points
from palpate.gpas.boundary import region
from palpate.gpas.sigmoid_fit import LOSSES, robust_scale, sigmoid_residual, solve_sigmoid

__all__ = ["PlateauFit", "DegenerateFit", "fit_plateaus", "signed_distance_to_level"]

F64 = NDArray[np.float64]


class DegenerateFit(DataError):
    """A plateau fit that cannot be trusted (the message says why)."""


@dataclass(frozen=True)
class PlateauFit:
    """A sigmoid fitted to values against their signed distance to a boundary.

    Attributes
    ----------
    low, high:
        The fitted plateaus (outside and inside), in the values' units.
    slope:
        ``k``, 1/m (the sigmoid rises from 12 % to 88 % over ``4 / k`` metres).
    offset:
        ``d0``, metres: where the fitted sigmoid crosses the midpoint, relative to the
        boundary the distances were measured to (positive: the true edge lies inside it).
    level:
        The midpoint ``(low + high) / 2``.
    residual_std:
        Robust (MAD-based) standard deviation of the residuals, the values' units.
    n, n_inside, n_outside:
        Samples used, and how many lie on each side (``d > 0`` / ``d < 0``).
    level_std:
        Standard error of ``level`` from the fit's Jacobian, the values' units.
    """

    low: float
    high: float
    slope: float
    offset: float
    level: float
    residual_std: float
    n: int
    n_inside: int
    n_outside: int
    level_std: float = 0.0

    def __post_init__(self) -> None:
        for name in ("low", "high", "slope", "offset", "level", "residual_std"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise DataError(f"PlateauFit.{name} must be finite; got {v!r}")

    def predict(self, distance: ArrayLike) -> F64:
        """The fitted sigmoid (m,) at signed distances ``distance`` (m,), metres."""
        d = np.asarray(distance, dtype=np.float64)
        return self.low + (self.high - self.low) * expit(self.slope * (d - self.offset))

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def fit_plateaus(
    distance: ArrayLike,
    values: ArrayLike,
    *,
    slope_bounds: tuple[float, float] = (100.0, 5.0e4),
    min_samples: int = 8,
    min_per_side: int = 3,
    loss: str = "soft_l1",
    reject_at_lower_bound: bool = True,
    start: PlateauFit | None = None,
    solver: str = "lm",
) -> PlateauFit:
    """Robust fit of ``y = low + (high - low) expit(k (d - d0))`` to samples.

    Parameters
    ----------
    distance:
        (n,) signed distances of the samples to a boundary estimate, metres, positive
        inside.
    values:
        (n,) measured values (any units; larger = stiffer).
    slope_bounds:
        Bounds on ``k``, 1/m (default: transitions between 40 mm and 0.08 mm wide).
    min_samples, min_per_side:
        Fewer samples, or fewer on either side of the boundary, is degenerate.
    loss:
        ``scipy.optimize.least_squares`` loss; the default ``soft_l1`` is applied with
        ``f_scale`` = 1.5 x the MAD-based residual scale of a first plain fit, so that a
        few outliers do not move the plateaus.
    reject_at_lower_bound:
        A slope at its lower bound is degenerate (the plateaus are extrapolated); pass
        False when the lower bound is itself chosen so that the plateaus are observed.
    start:
        A previous fit to start the first (plain) fit from instead of the medians of
        each side (its slope and offset clipped into the bounds): a warm start for data
        that changed little, fewer iterations, and possibly another local optimum.
    solver:
        ``"lm"`` (default): :func:`palpate.gpas.sigmoid_fit.solve_sigmoid`, a few
        Levenberg-Marquardt steps on the same bounded cost (``linear`` and ``soft_l1``
        losses; others, and the rare fit it does not converge in 50 steps, go to scipy);
        ``"scipy"``: ``scipy.optimize.least_squares`` (trust-region reflective), the
        reference.

    Returns the :class:`PlateauFit`; raises :class:`DegenerateFit` when the data cannot
    determine both plateaus.
    """
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    y = np.asarray(values, dtype=np.float64).reshape(-1)
    if d.shape != y.shape:
        raise DataError(f"distance and values must have the same length; got {d.shape} and {y.shape}")
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(y))):
        raise DataError("distance and values must be finite")
    lo_k, hi_k = slope_bounds
    if not (0 < lo_k < hi_k and math.isfinite(hi_k)):
        raise ConfigError(f"slope_bounds must satisfy 0 < lower < upper < inf; got {slope_bounds!r}")
    n = len(y)
    n_in, n_out = int((d > 0).sum()), int((d < 0).sum())
    if n < min_samples:
        raise DegenerateFit(f"plateau fit needs at least {min_samples} samples; got {n}")
    if min(n_in, n_out) < min_per_side:
        raise DegenerateFit(
            f"plateau fit needs at least {min_per_side} samples on each side of the boundary; "
            f"got {n_in} inside and {n_out} outside"
        )
    spread = float(np.ptp(y))
    if not spread > 0:
        raise DegenerateFit(f"no contrast: every value equals {y[0]!r}")
    dscale = float(np.median(np.abs(d))) or 1e-3
    k0 = float(np.clip(1.0 / dscale, lo_k * 1.01, hi_k / 1.01))
    low0 = float(np.median(y[d < 0]))
    high0 = float(np.median(y[d > 0]))
    if not high0 > low0:
        low0, high0 = float(np.quantile(y, 0.1)), float(np.quantile(y, 0.9))
    dlim = max(float(np.abs(d).max()), 1e-6)
    x0 = np.array([low0, high0, math.log(k0), 0.0])
    lb = np.array([-np.inf, -np.inf, math.log(lo_k), -dlim])
    ub = np.array([np.inf, np.inf, math.log(hi_k), dlim])
    if start is not None and start.high > start.low:
        ks = float(np.clip(start.slope, lo_k * 1.01, hi_k / 1.01))
        x0 = np.array([start.low, start.high, math.log(ks), float(np.clip(start.offset, -0.99 * dlim, 0.99 * dlim))])
    xs = np.array([spread, spread, 1.0, dscale])

    def resid(t: F64) -> F64:
        return sigmoid_residual(t, d, y, spread)

    def jac(t: F64) -> F64:
        # d resid / d (low, high, log k, d0), (n, 4), analytic: one sigmoid per call
        # instead of the five of a finite-difference Jacobian.
        k = math.exp(t[2])
        u = d - t[3]
        s = expit(k * u)
        g = (t[1] - t[0]) * s * (1.0 - s)
        J = np.empty((n, 4))
        J[:, 0] = 1.0 - s
        J[:, 1] = s
        J[:, 2] = g * k * u
        J[:, 3] = -g * k
        J /= spread
        return J

    if solver not in ("lm", "scipy"):
        raise ConfigError(f"solver must be 'lm' or 'scipy'; got {solver!r}")
    sol = None
    if solver == "lm" and loss in LOSSES:
        first = solve_sigmoid(d, y, spread, x0, lb, ub, xs)
        if first.converged:
            sol = solve_sigmoid(d, y, spread, first.x, lb, ub, xs, loss=loss, f_scale=robust_scale(resid(first.x)))
    if sol is not None and sol.converged:
        res_x, res_jac = sol.x, sol.jac
    else:  # scipy's driver: asked for, another loss, or the few steps did not converge
        try:
            first = least_squares(resid, x0, jac=jac, bounds=(lb, ub), x_scale=xs)
            res = least_squares(resid, first.x, jac=jac, bounds=(lb, ub), loss=loss,
                                f_scale=robust_scale(resid(first.x)), x_scale=xs)
        except (ValueError, FloatingPointError) as exc:  # pragma: no cover - scipy guards most cases
            raise DegenerateFit(f"plateau fit failed: {exc}") from exc
        if not res.success:
            raise DegenerateFit(f"plateau fit did not converge: {res.message}")
        res_x, res_jac = res.x, res.jac
    low, high, logk, off = (float(v) for v in res_x)
    k = math.exp(logk)
    r = resid(res_x) * spread
    rstd = float(np.median(np.abs(r - np.median(r)))) * 1.4826
    if not high > low:
        raise DegenerateFit(f"plateau fit found no step: low {low:.4g} >= high {high:.4g}")
    if reject_at_lower_bound and k <= lo_k * 1.02:
        raise DegenerateFit(f"plateau fit slope {k:.3g} /m is at its lower bound {lo_k:.3g} /m: the plateaus are extrapolated")
    level = 0.5 * (low + high)
    if not (float(y.min()) < level < float(y.max())):
        raise DegenerateFit(f"plateau midpoint {level:.4g} lies outside the data [{y.min():.4g}, {y.max():.4g}]")
    J = np.asarray(res_jac, dtype=np.float64)
    try:
        cov = np.linalg.pinv(J.T @ J) * (rstd / spread) ** 2
        lstd = 0.5 * math.sqrt(max(float(cov[0, 0] + cov[1, 1] + 2.0 * cov[0, 1]), 0.0))
    except np.linalg.LinAlgError:  # pragma: no cover
        lstd = math.inf
    if not math.isfinite(lstd):
        raise DegenerateFit("plateau fit's level has no finite standard error")
    return PlateauFit(low, high, k, off, level, rstd, n, n_in, n_out, lstd)


def signed_distance_to_level(
    points: ArrayLike,
    mu: ArrayLike,
    workspace: Workspace,
    level: float,
) -> F64:
    """Signed distance (m,), metres, from ``points`` (m, 2) to the contour ``{mu = level}``.

    Positive inside ``{mu > level}`` (the region's polygons decide the side); NaN-free:
    with no contour at all every distance is ``-inf``/``+inf`` by side. Where every point
    is a grid point the side is read from the grid, ``mu > level`` there: a grid point is
    a vertex of the filled contour, inside its polygons exactly when its value exceeds
    the level, so the polygons are not built (a test checks the two agree).
    """
    p = as_points(points)
    m = np.asarray(mu, dtype=np.float64).reshape(-1)
    cells = _grid_indices(p, workspace)
    if cells is not None and len(m) == workspace.nx * workspace.ny:
        inside = m[cells] > level
    else:
        reg = region(mu, workspace, level)
        inside = shapely.contains_xy(reg, p[:, 0], p[:, 1]) if not reg.is_empty else np.zeros(len(p), dtype=bool)
    lines = _crossing_lines(m, workspace, level)
    if lines.is_empty:
        dist = np.full(len(p), np.inf)
    else:
        dist = shapely.distance(lines, shapely.points(p))
    return np.where(inside, dist, -dist)


def _grid_indices(points: F64, workspace: Workspace) -> NDArray[np.intp] | None:
    """Indices (m,) into ``workspace.grid`` of ``points`` (m, 2) when each is exactly a grid
    point, else None."""
    xs, ys = workspace.axes
    ix = np.clip(np.searchsorted(xs, points[:, 0]), 0, len(xs) - 1)
    iy = np.clip(np.searchsorted(ys, points[:, 1]), 0, len(ys) - 1)
    if not (np.array_equal(xs[ix], points[:, 0]) and np.array_equal(ys[iy], points[:, 1])):
        return None
    return np.asarray(iy * len(xs) + ix, dtype=np.intp)


def _crossing_lines(mu: F64, workspace: Workspace, level: float) -> BaseGeometry:
    """:func:`~palpate.gpas.boundary.isolines` contoured over the grid's window around
    the cells the level crosses (a cell's segment depends on its four corners only, so
    the lines are the same segments; contouring the whole grid scans every cell)."""
    z = mu.reshape(workspace.ny, workspace.nx)
    above = z >= level
    below = z <= level
    # a cell is crossed where its corners are not all strictly on one side
    cross = (above[:-1, :-1] | above[1:, :-1] | above[:-1, 1:] | above[1:, 1:]) & (
        below[:-1, :-1] | below[1:, :-1] | below[:-1, 1:] | below[1:, 1:])
    rows, cols = np.flatnonzero(cross.any(axis=1)), np.flatnonzero(cross.any(axis=0))
    if not len(rows):
        return MultiLineString()
    r0, r1 = max(int(rows[0]) - 1, 0), min(int(rows[-1]) + 3, workspace.ny)
    c0, c1 = max(int(cols[0]) - 1, 0), min(int(cols[-1]) + 3, workspace.nx)
    xs, ys = workspace.axes
    gen = contourpy.contour_generator(xs[c0:c1], ys[r0:r1], z[r0:r1, c0:c1], line_type=contourpy.LineType.Separate)
    lines = [ln for ln in gen.lines(level) if len(ln) >= 2]
    return MultiLineString(lines) if lines else MultiLineString()
