"""The tumor boundary as a level set of the GP mean, and how far it is from the truth.

The estimated tumor is ``{x : mu(x) > h}`` over the workspace. Its polygons come from
contourpy's filled contours of the grid mean, extended to the workspace border (the
grid holds cell centres, so the outer half cell repeats the edge values), which closes
regions along the border and keeps holes. The error metric of the thesis is the area of
the symmetric difference between that region and the true tumor, as % of the search
area.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import contourpy
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import MultiLineString, MultiPolygon
from shapely.geometry.base import BaseGeometry

from palpate.errors import ConfigError, DataError, NoContrastError
from palpate.geometry import Shape, Workspace, _filled_to_polygons

__all__ = [
    "implicit_level", "region", "isolines", "supported_components", "BoundaryMetrics", "evaluate", "hausdorff_distance",
    "symmetric_difference_percent",
]

F64 = NDArray[np.float64]

#: Relative contrast below which the level set is declared undefined.
MIN_CONTRAST = 1e-9


def implicit_level(mu: ArrayLike, alpha: float = 0.5) -> float:
    """The thesis's level ``h = min mu + alpha (max mu - min mu)`` over the grid.

    The thesis prints ``h = alpha (max mu - min mu)``; a level between the extremes is
    what it means. Raises ``NoContrastError`` when the map is flat and
    ``ConfigError`` when ``alpha`` is outside (0, 1).
    """
    if not (isinstance(alpha, int | float) and 0.0 < alpha < 1.0):
        raise ConfigError(f"alpha must be in (0, 1); got {alpha!r}")
    m = np.asarray(mu, dtype=np.float64)
    if m.size == 0 or not np.all(np.isfinite(m)):
        raise DataError("the mean map is empty or not finite: boundary not estimated")
    lo, hi = float(m.min()), float(m.max())
    if hi - lo <= MIN_CONTRAST * max(1.0, abs(hi), abs(lo)):
        raise NoContrastError(f"no contrast in the stiffness map (min = max = {lo:.6g}): boundary not estimated")
    return lo + alpha * (hi - lo)


def region(mu: ArrayLike, workspace: Workspace, level: float) -> BaseGeometry:
    """The region ``{mu > level}`` as a shapely (Multi)Polygon, possibly empty.

    ``mu`` is (ny * nx,) on ``workspace.grid`` (row-major in y) or (ny, nx).
    """
    z = np.asarray(mu, dtype=np.float64).reshape(workspace.ny, workspace.nx)
    if not math.isfinite(level):
        raise DataError(f"level must be finite; got {level!r}")
    xs, ys = workspace.axes
    x0, y0, x1, y1 = workspace.bounds
    xe = np.concatenate([[x0], xs, [x1]])
    ye = np.concatenate([[y0], ys, [y1]])
    ze = np.pad(z, 1, mode="edge")
    top = float(ze.max())
    if top <= level:
        return MultiPolygon()
    gen = contourpy.contour_generator(xe, ye, ze, fill_type=contourpy.FillType.OuterOffset)
    polys = _filled_to_polygons(gen.filled(level, top + 1.0 + abs(top)))
    if not polys:
        return MultiPolygon()
    return shapely.unary_union(polys)


def isolines(mu: ArrayLike, workspace: Workspace, level: float) -> BaseGeometry:
    """The contour lines ``{mu = level}`` (a shapely MultiLineString, possibly empty).

    ``mu`` is (ny * nx,) on ``workspace.grid`` (row-major in y) or (ny, nx). Unlike the
    boundary of :func:`region`, these lines do not include the
    workspace border where a region touches it.
    """
    z = np.asarray(mu, dtype=np.float64).reshape(workspace.ny, workspace.nx)
    xs, ys = workspace.axes
    gen = contourpy.contour_generator(xs, ys, z, line_type=contourpy.LineType.Separate)
    lines = [ln for ln in gen.lines(level) if len(ln) >= 2]
    return MultiLineString(lines) if lines else MultiLineString()


def supported_components(estimate: BaseGeometry, points: ArrayLike, values: ArrayLike, level: float) -> BaseGeometry:
    """The components of ``estimate`` that contain a measurement above ``level``.

    ``points`` (n, 2), metres, and ``values`` (n,) are the measurements. A component of
    ``{mu > h}`` without any measurement above ``h`` inside it is the model's
    extrapolation, not a finding: a smooth kernel's mean overshoots the level in
    unexplored tissue next to a sharp bend (small islands at the border of the search
    region, with an SE kernel at low noise). When no component is
    supported, ``estimate`` is returned unchanged (nothing to prefer).
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if len(P) != len(v):
        raise DataError(f"points and values must have the same length; got {len(P)} and {len(v)}")
    parts = list(getattr(estimate, "geoms", [estimate]))
    if estimate.is_empty or not parts:
        return estimate
    above = P[v > level]
    if len(above) == 0:
        return estimate
    keep = [g for g in parts if bool(np.any(shapely.contains_xy(g, above[:, 0], above[:, 1])))]
    if not keep or len(keep) == len(parts):
        return estimate
    return shapely.unary_union(keep)


@dataclass(frozen=True)
class BoundaryMetrics:
    """How well an estimated region matches the true tumor.

    Attributes
    ----------
    error_percent:
        Symmetric-difference area as % of the search area (the thesis's metric).
    error_mm2:
        The same area in mm^2.
    sensitivity:
        Fraction of the true tumor's area inside the estimate.
    specificity:
        Fraction of the healthy area outside the estimate.
    hausdorff_mm:
        Hausdorff distance between the two boundaries, mm (inf if the estimate is empty).
    estimated_area_mm2, true_area_mm2:
        Areas, mm^2.
    """

    error_percent: float
    error_mm2: float
    sensitivity: float
    specificity: float
    hausdorff_mm: float
    estimated_area_mm2: float
    true_area_mm2: float

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def evaluate(estimate: BaseGeometry, truth: Shape, workspace: Workspace) -> BoundaryMetrics:
    """Compare an estimated region with the true tumor over ``workspace``."""
    t = truth.geometry
    est = estimate.intersection(workspace.polygon) if not estimate.is_empty else estimate
    sym = est.symmetric_difference(t).area if not est.is_empty else t.area
    inter = est.intersection(t).area if not est.is_empty else 0.0
    healthy = workspace.area - t.area
    false_pos = est.area - inter if not est.is_empty else 0.0
    if est.is_empty:
        haus = math.inf
    else:
        haus = hausdorff_distance(est.boundary, t.boundary) * 1e3
    return BoundaryMetrics(
        error_percent=100.0 * sym / workspace.area,
        error_mm2=sym * 1e6,
        sensitivity=inter / t.area,
        specificity=1.0 - false_pos / healthy if healthy > 0 else 1.0,
        hausdorff_mm=haus,
        estimated_area_mm2=(0.0 if est.is_empty else est.area) * 1e6,
        true_area_mm2=t.area * 1e6,
    )


def hausdorff_distance(a: BaseGeometry, b: BaseGeometry) -> float:
    """The discrete Hausdorff distance between two lines, metres: the largest distance
    from a vertex of either to the other line (``shapely.hausdorff_distance``'s value).

    Each vertex's distance is bounded first by the nearest vertex of the other line (a
    k-d tree): it is at most that vertex's distance ``r`` and at least
    ``sqrt(r^2 - L^2 / 4)``, ``L`` the other line's longest segment (the nearest point
    of a segment lies within ``L / 2`` of one of its ends). Only the vertices whose upper
    bound reaches the best lower bound get their exact distance, largest bound first; on
    a densely sampled boundary these are a handful instead of every vertex pair.
    """
    if a.is_empty or b.is_empty:
        return math.inf
    return max(_oriented_hausdorff(a, b), _oriented_hausdorff(b, a))


def _oriented_hausdorff(a: BaseGeometry, b: BaseGeometry) -> float:
    """Largest distance from a vertex of ``a`` to the line ``b``, metres."""
    from scipy.spatial import cKDTree

    pa = shapely.get_coordinates(a)
    cb, part = shapely.get_coordinates(shapely.get_parts(b), return_index=True)
    same = part[1:] == part[:-1]
    seg = np.linalg.norm(np.diff(cb, axis=0)[same], axis=1) if len(cb) > 1 else np.zeros(0)
    half = 0.5 * float(seg.max()) if len(seg) else 0.0
    upper, _ = cKDTree(cb).query(pa)
    lower = float(np.sqrt(np.maximum(upper * upper - half * half, 0.0)).max())
    cand = np.flatnonzero(upper >= lower)
    cand = cand[np.argsort(-upper[cand], kind="stable")]
    best = -math.inf
    for c0 in range(0, len(cand), 64):
        chunk = cand[c0 : c0 + 64]
        if best >= upper[chunk[0]]:
            break
        best = max(best, float(shapely.distance(shapely.points(pa[chunk]), b).max()))
    return best


def symmetric_difference_percent(mu: ArrayLike, workspace: Workspace, level: float, truth: Shape) -> float:
    """Shortcut: symmetric-difference error (% of search area) of ``{mu > level}``."""
    return evaluate(region(mu, workspace, level), truth, workspace).error_percent
