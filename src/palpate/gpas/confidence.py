"""Confident inside/outside sets, the margin between them, and a stopping rule.

Besides the point estimate ``{mu > h}``, a surgeon needs what is inside the tumor with
high probability and what is outside it:

    inside  = {x : mu(x) - z sigma_h(x) > h}
    outside = {x : mu(x) + z sigma_h(x) < h}
    margin  = the rest (the band the boundary lies in)

with ``sigma_h(x)^2 = sigma(x)^2 + s_h^2`` (``s_h``: the level's own standard error, 0
for a known level). ``z`` is chosen so that, under the GP posterior, the *whole* sets are
right with probability >= 1 - delta (a simultaneous band, not a pointwise one): ``z`` is
the (1 - delta) quantile of ``max_x |f(x) - mu(x)| / sigma_h(x)`` over the grid points
that could be misclassified, estimated from joint posterior draws
(:func:`simultaneous_z`). ``method="pointwise"`` uses ``z = Phi^-1(1 - delta)`` instead
(each point right with probability 1 - delta; the sets are then too large).

The margin's width is measured along the estimated boundary ``{mu = h}``: at each point
``p`` of the contour, ``w(p) = dist(p, inside) + dist(p, outside)``; the report gives the
mean and the maximum of ``w`` in mm.

The stopping rule uses the expected misclassified area
``E|{f > h} triangle {mu > h}| = sum_x Phi(-|mu(x) - h| / sigma(x)) * cell area``
(Bect et al. 2012, the integrated misclassification probability).

Boundary neighbourhood. Both the band and the sum can be restricted to the grid points
within ``radius`` of the estimated boundary ``{mu = h}`` (:func:`boundary_neighbourhood`;
sessions use 2 lengthscales by default). Far from every sample, sigma is the prior's and
each such point is "uncertain" whatever the data near the tumor say: over the whole grid
the band's z and the expected misclassified area measure whether a *second* tumor could
hide in unexplored tissue, which the boundary model cannot answer. Beyond two
lengthscales the Matern 3/2 correlation with the boundary's samples is small
(``(1 + 2 sqrt 3) exp(-2 sqrt 3)``), so the data there do not inform the boundary either. The restricted quantities are therefore conditional on
"no stiff tissue farther than ``radius`` from the estimated boundary" (the search region
was chosen around one palpated tumor, and the EVR batches explore it); points outside
the neighbourhood are classified by the estimate. ``radius=None`` keeps the whole grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr, ndtri
from shapely.geometry import MultiPolygon
from shapely.geometry.base import BaseGeometry

from palpate.errors import ConfigError, DataError
from palpate.geometry import Shape, Workspace
from palpate.gp.model import GaussianProcess
from palpate.gpas.boundary import isolines, region
from palpate.gpas.snapshot import Level, Posterior

__all__ = [
    "boundary_neighbourhood",
    "intersect_confident_sets",
    "expected_misclassified_area",
    "simultaneous_z",
    "ConfidentSets",
    "confident_sets",
    "posterior_confident_sets",
    "posterior_misclassified_area",
    "ConfidenceCalibration",
    "band_scale_needed",
    "calibration_of",
]

F64 = NDArray[np.float64]


def _check_delta(delta: float) -> None:
    if not (isinstance(delta, int | float) and 0.0 < delta < 0.5):
        raise ConfigError(f"delta must be in (0, 0.5); got {delta!r}")


def boundary_neighbourhood(mu: ArrayLike, workspace: Workspace, level: float, radius: float) -> NDArray[np.bool_]:
    """Mask (N,) of the grid points within ``radius`` (m) of the contour ``{mu = level}``.

    All False when the mean has no contour at ``level``.
    """
    if not (radius > 0 and math.isfinite(radius)):
        raise ConfigError(f"radius must be positive and finite; got {radius!r}")
    lines = isolines(mu, workspace, level)
    g = workspace.grid
    if lines.is_empty:
        return np.zeros(len(g), dtype=bool)
    # Cheap prefilter: only points within the lines' bounds grown by radius.
    x0, y0, x1, y1 = lines.bounds
    near = (g[:, 0] >= x0 - radius) & (g[:, 0] <= x1 + radius) & (g[:, 1] >= y0 - radius) & (g[:, 1] <= y1 + radius)
    out = np.zeros(len(g), dtype=bool)
    idx = np.flatnonzero(near)
    out[idx] = shapely.dwithin(lines, shapely.points(g[idx]), radius)
    return out


def expected_misclassified_area(mu: ArrayLike, sigma: ArrayLike, level: float, cell_area: float,
                                mask: ArrayLike | None = None) -> float:
    """Expected area, m^2, of the symmetric difference between ``{f > h}`` and ``{mu > h}``.

    ``sum_x Phi(-|mu(x) - h| / sigma(x)) * cell_area`` over the grid (or over the points
    where ``mask`` (N,) is True, e.g. :func:`boundary_neighbourhood`); ``mu`` and
    ``sigma`` (N,) in the measurement's units, ``cell_area`` m^2 per grid point. Points
    with ``sigma = 0`` contribute 0 (0.5 exactly on the level).
    """
    m = np.asarray(mu, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    if m.shape != s.shape:
        raise DataError(f"mu and sigma must have the same shape; got {m.shape} and {s.shape}")
    if not (math.isfinite(level) and cell_area > 0):
        raise DataError(f"level must be finite and cell_area > 0; got {level!r}, {cell_area!r}")
    with np.errstate(divide="ignore", invalid="ignore"):
        z = -np.abs(m - level) / s
    z = np.where(np.isnan(z), 0.0, z)
    p = ndtr(z)
    if mask is not None:
        mk = np.asarray(mask, dtype=bool)
        if mk.shape != m.shape:
            raise DataError(f"mask must have the shape of mu {m.shape}; got {mk.shape}")
        p = p[mk]
    return float(p.sum() * cell_area)


def simultaneous_z(
    gp: GaussianProcess | Posterior,
    mu: ArrayLike,
    level: float,
    *,
    delta: float = 0.05,
    level_std: float = 0.0,
    n_samples: int = 2000,
    max_points: int = 1500,
    z_max: float = 6.0,
    rng: np.random.Generator | int | None = 0,
    mask: ArrayLike | None = None,
) -> float:
    """The ``z`` of a simultaneous (1 - delta) band on the points that could be misclassified.

    ``gp`` is an exact GP or a :class:`palpate.gpas.snapshot.Posterior` of one (its
    ``variance`` and ``grid_covariance`` are read).

    Candidates are the grid points with ``|mu - h| < z_max sigma_h``; at most
    ``max_points`` of them (the most ambiguous first, then spread by a stride) get a joint
    posterior draw ``f ~ N(mu, C)`` (``C`` from :meth:`GaussianProcess.grid_covariance`,
    plus the level's variance ``level_std^2`` as a common shift), and ``z`` is the
    (1 - delta) quantile over ``n_samples`` draws of ``max |f - mu| / sigma_h``. Never
    below the pointwise ``Phi^-1(1 - delta / 2)``. Seeded by ``rng``. With ``mask`` (N,)
    only the masked points are candidates (the band then holds on them only).
    """
    _check_delta(delta)
    m = np.asarray(mu, dtype=np.float64)
    var = gp.variance if isinstance(gp, Posterior) else gp.grid_variance
    sh = np.sqrt(var + level_std**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.abs(m - level) / sh
    t = np.where(np.isfinite(t), t, np.inf)
    ok = t < z_max
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool).reshape(ok.shape)
    cand = np.flatnonzero(ok)
    z_point = float(ndtri(1.0 - delta / 2.0))
    if len(cand) == 0:
        return z_point
    if len(cand) > max_points:
        order = cand[np.argsort(t[cand], kind="stable")]
        keep_first = order[: max_points // 2]
        rest = order[max_points // 2 :]
        stride = max(1, len(rest) // (max_points - len(keep_first)))
        cand = np.concatenate([keep_first, rest[::stride][: max_points - len(keep_first)]])
    C = gp.grid_covariance(cand)
    if level_std > 0:
        C = C + level_std**2
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    w, U = np.linalg.eigh(C)
    w = np.clip(w, 0.0, None)
    A = U * np.sqrt(w)
    draws = gen.standard_normal((len(cand), n_samples))
    dev = np.abs(A @ draws) / np.maximum(sh[cand], 1e-300)[:, None]
    zq = float(np.quantile(dev.max(axis=0), 1.0 - delta))
    return max(zq, z_point)


@dataclass(frozen=True)
class ConfidentSets:
    """Confident inside/outside sets of a level-set estimate (see the module docstring).

    Attributes
    ----------
    inside, outside:
        shapely (Multi)Polygons: inside (resp. outside) the tumor with probability
        >= 1 - delta jointly, under the model.
    margin:
        The workspace minus both sets: where the boundary lies.
    z:
        The band's multiplier on ``sigma_h``.
    delta:
        The sets' error probability.
    method:
        ``"simultaneous"`` or ``"pointwise"``.
    mean_width_mm, max_width_mm:
        Width of the margin along the estimated boundary, mm (``inf`` when a set is empty).
    margin_area_mm2:
        Area of the margin, mm^2.
    unknown:
        The part of the margin farther than a stated distance from the estimated
        boundary: tissue the data can vouch for neither way (unexplored), reported as
        unknown rather than outside; ``None`` when the sets were restricted to the
        boundary neighbourhood (there it is classified by the estimate).
    bands:
        Over the whole grid only (else ``None``): each model's ``(mu, sigma_h, z)``, grid
        arrays (N,), of which the sets are the intersection; :func:`band_scale_needed`
        reads them.
    """

    inside: BaseGeometry
    outside: BaseGeometry
    margin: BaseGeometry
    z: float
    delta: float
    method: str
    mean_width_mm: float
    max_width_mm: float
    margin_area_mm2: float
    unknown: BaseGeometry | None = None
    bands: tuple[tuple[F64, F64, float], ...] | None = None

    def __post_init__(self) -> None:
        _check_delta(self.delta)
        if not (self.z > 0 and math.isfinite(self.z)):
            raise DataError(f"ConfidentSets.z must be positive and finite; got {self.z!r}")

    def check(self, truth: Shape, *, tol_mm2: float = 0.0) -> tuple[bool, bool, float, float]:
        """Whether ``inside`` lies in ``truth`` and ``outside`` outside it.

        Returns ``(inside_ok, outside_ok, inside_excess_mm2, outside_excess_mm2)``: the
        excess areas are ``|inside minus truth|`` and ``|outside ∩ truth|`` in mm^2, and a
        set is ok when its excess is <= ``tol_mm2``.
        """
        t = truth.geometry
        ie = 0.0 if self.inside.is_empty else float(self.inside.difference(t).area) * 1e6
        oe = 0.0 if self.outside.is_empty else float(self.outside.intersection(t).area) * 1e6
        return ie <= tol_mm2, oe <= tol_mm2, ie, oe

    def summary(self) -> dict[str, float | str]:
        """A JSON-friendly summary (areas mm^2, widths mm)."""
        extra: dict[str, float | str] = {}
        if self.unknown is not None:
            extra["unknown_area_mm2"] = float(self.unknown.area) * 1e6
        return {**extra,
            "delta": self.delta,
            "z": self.z,
            "method": self.method,
            "inside_area_mm2": float(self.inside.area) * 1e6,
            "outside_area_mm2": float(self.outside.area) * 1e6,
            "margin_area_mm2": self.margin_area_mm2,
            "mean_width_mm": self.mean_width_mm,
            "max_width_mm": self.max_width_mm,
        }


def _margin_widths(mu: F64, workspace: Workspace, level: float, inside: BaseGeometry, outside: BaseGeometry,
                   spacing: float) -> tuple[float, float]:
    lines = isolines(mu, workspace, level)
    if lines.is_empty:
        return math.inf, math.inf
    if inside.is_empty or outside.is_empty:
        return math.inf, math.inf
    pts = []
    for ln in getattr(lines, "geoms", [lines]):
        L = ln.length
        k = max(2, int(math.ceil(L / spacing)) + 1)
        pts.append(shapely.line_interpolate_point(ln, np.linspace(0.0, L, k)))
    p = np.concatenate(pts)
    w = shapely.distance(inside, p) + shapely.distance(outside, p)
    return float(np.mean(w)) * 1e3, float(np.max(w)) * 1e3


def confident_sets(
    mu: ArrayLike,
    sigma: ArrayLike,
    workspace: Workspace,
    level: float,
    *,
    z: float,
    delta: float = 0.05,
    level_std: float = 0.0,
    method: str = "given",
    spacing: float = 1e-4,
    mask: ArrayLike | None = None,
) -> ConfidentSets:
    """Confident sets for grid mean ``mu`` (N,) and latent std ``sigma`` (N,) at level ``h``.

    ``z`` is the band multiplier (see :func:`simultaneous_z`); ``level_std`` the level's
    standard error (measurement units); ``spacing`` (m) is the step along the boundary at
    which the margin's width is measured. Where ``mask`` (N,) is False the band has zero
    width (the point is classified by the estimate ``mu > h``; see the module docstring
    on the boundary neighbourhood).
    """
    m = np.asarray(mu, dtype=np.float64)
    sh = np.sqrt(np.asarray(sigma, dtype=np.float64) ** 2 + level_std**2)
    if mask is not None:
        sh = np.where(np.asarray(mask, dtype=bool).reshape(sh.shape), sh, 0.0)
    inside = region(m - z * sh, workspace, level)
    outside = region(-(m + z * sh), workspace, -level)
    both = shapely.unary_union([g for g in (inside, outside) if not g.is_empty]) if not (inside.is_empty and outside.is_empty) else MultiPolygon()
    margin = workspace.polygon.difference(both) if not both.is_empty else workspace.polygon
    mean_w, max_w = _margin_widths(m, workspace, level, inside, outside, spacing)
    return ConfidentSets(inside, outside, margin, float(z), float(delta), method, mean_w, max_w, float(margin.area) * 1e6)


def intersect_confident_sets(sets: Sequence[ConfidentSets], mu: ArrayLike, workspace: Workspace, level: float,
                              *, spacing: float = 1e-4) -> ConfidentSets:
    """Sets confident under every model of ``sets``: the intersection of their inside sets
    and of their outside sets (margin widths measured along ``{mu = level}``, mu (N,))."""
    if not sets:
        raise ConfigError("intersect_confident_sets needs at least one ConfidentSets")
    inside, outside = sets[0].inside, sets[0].outside
    for c in sets[1:]:
        inside = inside.intersection(c.inside)
        outside = outside.intersection(c.outside)
    both = shapely.unary_union([g for g in (inside, outside) if not g.is_empty]) if not (inside.is_empty and outside.is_empty) else MultiPolygon()
    margin = workspace.polygon.difference(both) if not both.is_empty else workspace.polygon
    m = np.asarray(mu, dtype=np.float64)
    mean_w, max_w = _margin_widths(m, workspace, level, inside, outside, spacing)
    return ConfidentSets(inside, outside, margin, max(c.z for c in sets), sets[0].delta, sets[0].method, mean_w, max_w,
                         float(margin.area) * 1e6)


def posterior_misclassified_area(posterior: Posterior, level: float, *, radius: float | None = None) -> float:
    """Expected misclassified area, m^2, of ``posterior``'s estimate at ``level``, over the
    grid points within ``radius`` metres of the estimated boundary (``None``: the whole grid)."""
    mu = posterior.mean
    mask = None if radius is None else boundary_neighbourhood(mu, posterior.workspace, level, radius)
    return expected_misclassified_area(mu, posterior.sigma, level, posterior.workspace.cell_area, mask=mask)


def _refit(posterior: Posterior, kernel: str) -> tuple[GaussianProcess, F64]:
    """The exact GP of ``posterior``'s data under ``kernel`` (its other hyperparameters) and its
    level mean (detrended like the posterior's)."""
    ws = posterior.workspace
    g = GaussianProcess(replace(posterior.hyper, kernel=kernel), grid=ws.grid, mean=posterior.mean_basis, bounds=ws.bounds)
    g.add(posterior.X, posterior.y)
    mk = g.grid_mean
    if posterior.trend:
        mk = mk - (g.grid_trend() - g.beta()[0])
    return g, mk


def posterior_confident_sets(
    posterior: Posterior,
    level: Level,
    *,
    delta: float = 0.05,
    method: str = "simultaneous",
    rng: np.random.Generator | int | None = 0,
    radius: float | None = None,
    kernels: Sequence[str] | None = None,
    unknown_beyond: float | None = None,
    max_points: int = 1500,
) -> ConfidentSets:
    """Confident sets of ``posterior``'s estimate at ``level``, at ``1 - delta``.

    Uses the posterior's (level) mean and latent std, and the level's standard error
    ``level.std`` when the rule gives one. ``radius`` (metres) restricts the band to the
    boundary neighbourhood (:func:`boundary_neighbourhood`; ``None``: the whole grid).

    ``kernels``: the same data is also fitted with each of these kernels (exact GP, the
    posterior's other hyperparameters) and the sets are intersected
    (:func:`intersect_confident_sets`), so that they are confident under every model. A
    smooth kernel chosen for its fit of the edge (SE) is over-confident at low noise;
    adding Matern 3/2 makes the sets right far more often.

    ``unknown_beyond`` (metres; with ``radius=None`` only): the margin farther than this
    from the estimated boundary is also returned as ``unknown`` (:class:`ConfidentSets`).
    ``max_points``: the most grid points that get joint draws (:func:`simultaneous_z`).
    """
    _check_delta(delta)
    if method not in ("simultaneous", "pointwise"):
        raise ConfigError(f"method must be 'simultaneous' or 'pointwise'; got {method!r}")
    mu = posterior.mean
    h = float(level.value)
    s_h = float(level.std or 0.0)
    ws = posterior.workspace

    bands: list[tuple[F64, F64, float]] = []

    def one(gp: GaussianProcess | Posterior, m: F64, std: F64) -> ConfidentSets:
        mask = None if radius is None else boundary_neighbourhood(m, ws, h, float(radius))
        if method == "pointwise":
            z = float(ndtri(1.0 - delta))
        else:
            z = simultaneous_z(gp, m, h, delta=delta, level_std=s_h, rng=rng, mask=mask, max_points=max_points)
        bands.append((np.asarray(m), np.sqrt(np.asarray(std) ** 2 + s_h**2), float(z)))
        return confident_sets(m, std, ws, h, z=z, delta=delta, level_std=s_h, method=method, mask=mask)

    if method == "pointwise" and not kernels:
        return _with_unknown(one(posterior, mu, posterior.sigma), mu, ws, h, radius, unknown_beyond, bands)
    if not posterior.exact:
        raise ConfigError("confident sets (simultaneous, or under several kernels) need the exact GaussianProcess")
    out = [one(posterior, mu, posterior.sigma)]
    for k in kernels or ():
        if k == posterior.kernel:
            continue
        g, mk = _refit(posterior, k)
        out.append(one(g, mk, g.grid_std))
    sets = out[0] if len(out) == 1 else intersect_confident_sets(out, mu, ws, h)
    return _with_unknown(sets, mu, ws, h, radius, unknown_beyond, bands)


def _with_unknown(sets: ConfidentSets, mu: F64, workspace: Workspace, level: float, radius: float | None,
                  beyond: float | None, bands: Sequence[tuple[F64, F64, float]]) -> ConfidentSets:
    """``sets`` with ``unknown`` (its margin farther than ``beyond`` metres from
    ``{mu = level}``) and ``bands``, over the whole grid."""
    if radius is not None:
        return sets
    sets = replace(sets, bands=tuple(bands))
    if beyond is None:
        return sets
    lines = isolines(mu, workspace, level)
    unknown = sets.margin if lines.is_empty else sets.margin.difference(lines.buffer(float(beyond)))
    return replace(sets, unknown=unknown)


def band_scale_needed(sets: ConfidentSets, level: float, truth: ArrayLike) -> float:
    """The smallest factor ``c >= 0`` on every model's band ``z sigma_h`` with which the
    grid points of ``sets`` would all be classified right: no point of the tumor in the
    outside set, no healthy point in the inside set (``truth`` (N,) True inside the tumor).

    The calibration of the confident sets by simulation: over many simulated trials, the
    sets are right at ``1 - delta`` when the ``1 - delta`` quantile of this factor is at
    most 1 (:func:`calibration_of`). Needs the sets over the whole grid (``bands``).
    """
    if sets.bands is None:
        raise ConfigError("band_scale_needed needs confident sets over the whole grid (radius=None)")
    t = np.asarray(truth, dtype=bool)
    r_out = np.full(t.shape, np.inf)
    r_in = np.full(t.shape, np.inf)
    for m, sh, z in sets.bands:
        with np.errstate(divide="ignore", invalid="ignore"):
            d = (level - m) / (z * sh)
        d = np.where(np.isnan(d), 0.0, d)
        r_out = np.minimum(r_out, d)
        r_in = np.minimum(r_in, -d)
    c_out = float(r_out[t].max()) if t.any() else 0.0
    c_in = float(r_in[~t].max()) if (~t).any() else 0.0
    return max(0.0, c_out, c_in)


@dataclass(frozen=True)
class ConfidenceCalibration:
    """How often confident sets were right over a set of trials.

    ``n`` trials; ``inside_ok``/``outside_ok``/``both_ok`` count the trials whose inside set
    lay in the tumor, whose outside set lay outside it, and both.
    """

    n: int
    inside_ok: int
    outside_ok: int
    both_ok: int

    def __post_init__(self) -> None:
        if not (self.n >= 0 and 0 <= self.both_ok <= min(self.inside_ok, self.outside_ok) <= self.n):
            raise DataError(f"inconsistent calibration counts: {self!r}")

    @property
    def coverage(self) -> float:
        """Fraction of trials with both sets right."""
        return self.both_ok / self.n if self.n else math.nan


def calibration_of(results: Sequence[tuple[bool, bool]], scales: Sequence[float] | None = None, *,
                   delta: float = 0.05) -> tuple[ConfidenceCalibration, float | None]:
    """The calibration of a simulation: ``results`` holds each trial's ``(inside_ok,
    outside_ok)``; ``scales`` each trial's :func:`band_scale_needed`. Returns the counts
    and the ``1 - delta`` quantile of the scales (``None`` without them): the factor the
    band would need for the sets to be right in ``1 - delta`` of these trials (at most 1:
    the band is wide enough)."""
    _check_delta(delta)
    cal = ConfidenceCalibration(len(results), sum(bool(a) for a, _ in results), sum(bool(b) for _, b in results),
                                sum(bool(a and b) for a, b in results))
    q = None if not scales else float(np.quantile(np.asarray(scales, dtype=np.float64), 1.0 - delta))
    return cal, q
