"""Whether a tumor above a stated size could still hide in unexplored tissue.

A stiff disk of radius ``r`` centred at ``c`` is tissue with ``f > h`` on all of
``D(c, r)``. Under the GP posterior its probability is at most the smallest pointwise
probability over the disk, and at most the smallest over any subset of it; palpate uses
the union ``U(c)`` of three axis-aligned rectangles inscribed in the disk (corners at 22.5,
45 and 67.5 degrees; about 90 % of its area), so that the bound is six one-dimensional
minimum filters on the grid:

    p(x) = P(f(x) > h) = Phi((mu(x) - h) / sigma_h(x)),   sigma_h^2 = sigma^2 + s_h^2
    q(c) = min over U(c) of p(x)  >=  P(f > h on all of D(c, r))

``s_h`` is the level's own standard error. The *hidden-tumor probability* of a posterior
is ``max q(c)`` over the centres ``c`` whose ``U(c)`` does not touch the estimated region
``{mu > h}`` (a disk there would be a tumor the estimate does not contain). Far from
every sample ``q`` is the prior's ``Phi((m0 - h) / s_f)`` (about 0.16 for a zero-mean GP
whose signal std is half the range and ``h`` half-way up): a measurement close enough to
every such disk to pull sigma down somewhere in it drives it below a bound.

* :func:`hidden_tumor_map` and :func:`hidden_tumor_probability` compute ``q`` and its
  maximum.
* :func:`coverage_score`: a batch score that spends the first picks of a batch on the
  centre of the most probable hidden disk (recomputed after each pick, with the
  variance-only update of the batch), while the probability is above the bound.
* :func:`coverage_batch`: a batch of such picks only, as many as the bound needs (the
  extra batches of a session whose iterations ended with the bound not met).
* :func:`region_summary`: the components of a reported region, with their areas.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import maximum_filter, minimum_filter
from scipy.special import ndtr
from shapely.geometry.base import BaseGeometry

from palpate.errors import ConfigError
from palpate.geometry import Workspace
from palpate.gp.protocol import GridModel
from palpate.gpas.planning import Batch, safe_argmax

__all__ = [
    "square_half_cells",
    "footprint_half_cells",
    "clear_centres",
    "hidden_tumor_map",
    "hidden_tumor_probability",
    "coverage_score",
    "coverage_batch",
    "RegionSummary",
    "region_summary",
]

F64 = NDArray[np.float64]


def square_half_cells(workspace: Workspace, radius: float) -> tuple[int, int]:
    """Half-widths ``(kx, ky)`` in grid cells of the square inscribed in a disk of
    ``radius`` metres (at least 0: a disk smaller than a cell is the cell)."""
    if not (isinstance(radius, int | float) and math.isfinite(radius) and radius > 0):
        raise ConfigError(f"the smallest tumor radius must be a positive length in metres; got {radius!r}")
    a = radius / math.sqrt(2.0)
    dx, dy = workspace.width / workspace.nx, workspace.height / workspace.ny
    return max(0, int(math.floor(a / dx))), max(0, int(math.floor(a / dy)))


#: Angles (degrees) of the corners of the rectangles inscribed in the disk.
_CORNERS_DEG = (22.5, 45.0, 67.5)


def footprint_half_cells(workspace: Workspace, radius: float) -> tuple[tuple[int, int], ...]:
    """Half-widths ``(kx, ky)`` in grid cells of the rectangles inscribed in a disk of
    ``radius`` metres whose union is the footprint of :func:`hidden_tumor_map`."""
    square_half_cells(workspace, radius)  # validates radius
    dx, dy = workspace.width / workspace.nx, workspace.height / workspace.ny
    out = []
    for a in _CORNERS_DEG:
        t = math.radians(a)
        out.append((max(0, int(math.floor(radius * math.cos(t) / dx))),
                    max(0, int(math.floor(radius * math.sin(t) / dy)))))
    return tuple(out)


def clear_centres(mean: F64, workspace: Workspace, level: float, *, radius: float) -> NDArray[np.bool_]:
    """Whether each grid point's disk footprint (the rectangles of
    :func:`footprint_half_cells`) lies clear of the estimated region ``{mean > level}``,
    (N,); ``mean`` (N,) in measurement units. It depends on the mean and the level only,
    so a batch's picks share it."""
    above = np.asarray(mean, dtype=np.float64).reshape(workspace.ny, workspace.nx) > level
    touched = np.zeros(above.shape, dtype=bool)
    for kx, ky in footprint_half_cells(workspace, radius):
        touched |= maximum_filter(above, size=(2 * ky + 1, 2 * kx + 1), mode="nearest")
    return ~touched.reshape(-1)


def hidden_tumor_map(mean: F64, sigma: F64, workspace: Workspace, level: float, *, radius: float,
                     level_std: float = 0.0, eligible: NDArray[np.bool_] | None = None
                     ) -> tuple[F64, NDArray[np.bool_]]:
    """``(q, eligible)``, each (N,): the bound ``q(c)`` on the probability of a stiff disk
    of ``radius`` metres centred at each grid point, and whether that centre's square lies
    clear of the estimated region ``{mean > level}``.

    ``mean``, ``sigma`` (N,) in measurement units, ``level_std`` the level's standard error;
    ``eligible``: :func:`clear_centres` of the same mean, level and radius where the
    caller kept it (computed here otherwise).
    """
    nx, ny = workspace.nx, workspace.ny
    m = np.asarray(mean, dtype=np.float64).reshape(ny, nx)
    s = np.sqrt(np.asarray(sigma, dtype=np.float64).reshape(ny, nx) ** 2 + float(level_std) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (m - level) / s
    t = np.where(np.isnan(t), 0.0, t)
    p = ndtr(t)
    q = np.ones_like(p)
    for kx, ky in footprint_half_cells(workspace, radius):
        q = np.minimum(q, minimum_filter(p, size=(2 * ky + 1, 2 * kx + 1), mode="nearest"))
    if eligible is None:
        eligible = clear_centres(mean, workspace, level, radius=radius)
    return q.reshape(-1), eligible


def hidden_tumor_probability(mean: F64, sigma: F64, workspace: Workspace, level: float, *, radius: float,
                             level_std: float = 0.0) -> float:
    """The largest ``q(c)`` over the eligible centres (0 when none is eligible): an upper
    bound, under the model, on the probability that a stiff disk of ``radius`` metres lies
    anywhere outside the estimated region (see the module docstring)."""
    q, ok = hidden_tumor_map(mean, sigma, workspace, level, radius=radius, level_std=level_std)
    return float(q[ok].max()) if ok.any() else 0.0


def coverage_score(base: Callable[[F64, F64], F64], mean: F64, workspace: Workspace, level: float, *, radius: float,
                   bound: float, per_batch: int, level_std: float = 0.0) -> Callable[[F64, F64], F64]:
    """A greedy batch score: while the hidden-tumor probability (under the batch's
    variance-only updates so far) is above ``bound``, and for at most ``per_batch`` picks,
    ``q`` on the eligible centres (the centre of the most probable hidden disk wins); then
    ``base(mu, sigma)``. ``mean`` (N,) is the level mean the region is taken from."""
    used = [0]
    clear = clear_centres(mean, workspace, level, radius=radius)

    def score(mu: F64, sigma: F64) -> F64:
        if used[0] < per_batch:
            q, ok = hidden_tumor_map(mean, sigma, workspace, level, radius=radius, level_std=level_std, eligible=clear)
            if ok.any() and float(q[ok].max()) > bound:
                used[0] += 1
                return np.where(ok, q, -1.0)
            used[0] = per_batch  # covered: the rest of the batch is the acquisition's
        return base(mu, sigma)

    return score


def coverage_batch(gp: GridModel, mean: F64, workspace: Workspace, level: float, *, radius: float, bound: float,
                   size: int, allowed: NDArray[np.bool_], level_std: float = 0.0) -> Batch | None:
    """Up to ``size`` picks, each the centre of the most probable hidden disk under the
    variance-only update of the picks before it, until the probability is at most
    ``bound``; ``None`` when it already is. ``mean`` (N,) is the level mean."""
    if gp.grid is None:
        raise ConfigError("coverage_batch needs a GP with a candidate grid")
    fantasy = gp.fantasy()
    mask = allowed.copy()
    clear = clear_centres(mean, workspace, level, radius=radius)
    chosen: list[int] = []
    for _ in range(size):
        q, ok = hidden_tumor_map(mean, np.sqrt(fantasy.variance), workspace, level, radius=radius, level_std=level_std,
                                 eligible=clear)
        ok = ok & mask
        if not ok.any() or float(q[ok].max()) <= bound:
            break
        i = safe_argmax(np.where(ok, q, -np.inf))
        chosen.append(i)
        mask[i] = False
        fantasy.add(gp.grid[i])
    if not chosen:
        return None
    idx = np.asarray(chosen, dtype=np.intp)
    return Batch(points=np.asarray(gp.grid[idx]), indices=idx, fantasy=fantasy)


@dataclass(frozen=True)
class RegionSummary:
    """The components of a reported region: ``count`` and each one's area, mm^2, largest
    first (``areas_mm2``), and each one's centroid, mm (``centroids_mm``)."""

    count: int
    areas_mm2: tuple[float, ...]
    centroids_mm: tuple[tuple[float, float], ...]

    def to_dict(self) -> dict[str, object]:
        return {"count": self.count, "areas_mm2": list(self.areas_mm2),
                "centroids_mm": [list(c) for c in self.centroids_mm]}

    def text(self) -> str:
        """``"2 regions: 123.4 mm², 28.1 mm²"``."""
        if not self.count:
            return "no region"
        word = "region" if self.count == 1 else "regions"
        return f"{self.count} {word}: " + ", ".join(f"{a:.1f} mm²" for a in self.areas_mm2)


def region_summary(geometry: BaseGeometry, *, min_area_mm2: float = 0.0) -> RegionSummary:
    """The polygons of ``geometry`` (a (Multi)Polygon, metres) with area above
    ``min_area_mm2``, largest first."""
    parts = [g for g in getattr(geometry, "geoms", [geometry]) if not g.is_empty and g.area * 1e6 > min_area_mm2]
    parts.sort(key=lambda g: -g.area)
    return RegionSummary(len(parts), tuple(float(g.area) * 1e6 for g in parts),
                         tuple((float(g.centroid.x) * 1e3, float(g.centroid.y) * 1e3) for g in parts))
