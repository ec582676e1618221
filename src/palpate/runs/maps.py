"""Stiffness maps from dense samples (raster scans, recordings) and their figures."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import MultiPolygon
from shapely.geometry.base import BaseGeometry

from palpate.errors import DataError
from palpate.geometry import Shape, Workspace
from palpate.gpas.boundary import implicit_level, region
from palpate.runs.outputs import atomic_output

__all__ = ["delaunay_map", "map_region", "plot_samples_map", "region_parts"]

F64 = NDArray[np.float64]


def delaunay_map(points: ArrayLike, values: ArrayLike, workspace: Workspace) -> F64:
    """Linear interpolation over the Delaunay triangulation of ``points`` (m, 2) metres
    (the thesis's raster map), evaluated on ``workspace.grid`` (N,); grid points outside
    the samples' convex hull take the nearest sample's value."""
    from scipy.interpolate import griddata

    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    ok = np.isfinite(v) & np.all(np.isfinite(p), axis=1)
    if ok.sum() < 3:
        raise DataError(f"a Delaunay map needs at least 3 finite samples; got {int(ok.sum())}")
    p, v = p[ok], v[ok]
    g = workspace.grid
    mu = griddata(p, v, g, method="linear")
    out = ~np.isfinite(mu)
    if out.any():
        mu[out] = griddata(p, v, g[out], method="nearest")
    return np.asarray(mu, dtype=np.float64)


def map_region(mu: ArrayLike, workspace: Workspace, alpha: float, *, support: BaseGeometry | None = None) -> BaseGeometry:
    """``{mu > h}`` with the thesis's implicit level ``h = min + alpha (max - min)``.

    ``support``: the area the samples vouch for (a polygon, metres; for a recording
    :attr:`palpate.runs.recordings.SweepRecording.support`). The level is then taken over
    the grid points inside it and the region is clipped to it: where no sample reaches,
    the map is an extrapolation and no tumor is claimed."""
    m = np.asarray(mu, dtype=np.float64).reshape(-1)
    if support is None:
        return region(m, workspace, implicit_level(m, alpha))
    inside = shapely.contains_xy(support, workspace.grid[:, 0], workspace.grid[:, 1])
    if not inside.any():
        raise DataError("the support holds no grid point of the workspace")
    clipped = region(m, workspace, implicit_level(m[inside], alpha)).intersection(support)
    # an intersection may carry the lines and points where the two only touch
    polys = [g for g in shapely.get_parts(shapely.get_parts(clipped)) if g.geom_type == "Polygon"]
    return shapely.unary_union(polys) if polys else MultiPolygon()


def region_parts(region: BaseGeometry, *, min_area: float = 0.0) -> list[BaseGeometry]:
    """The polygons of ``region`` with an area above ``min_area`` m^2, largest first."""
    parts = [g for g in getattr(region, "geoms", [region]) if not g.is_empty and g.area > min_area]
    return sorted(parts, key=lambda g: -g.area)


def region_extent(part: BaseGeometry) -> tuple[float, float, float]:
    """``(fraction of its convex hull, long side m, short side m)`` of one region polygon:
    how compact it is, and the sides of the smallest rectangle enclosing it (a streak
    along a row is long and narrow)."""
    box = np.asarray(part.minimum_rotated_rectangle.exterior.coords)
    sides = np.linalg.norm(np.diff(box[:3], axis=0), axis=1) if len(box) >= 3 else np.zeros(2)
    hull = part.convex_hull.area
    return (float(part.area / hull) if hull > 0 else 0.0, float(sides.max()), float(sides.min()))


def plot_samples_map(
    path: str | Path,
    workspace: Workspace,
    mu: ArrayLike,
    points: ArrayLike,
    *,
    boundary: BaseGeometry | None = None,
    truth: Shape | None = None,
    title: str = "",
    protect: Sequence[str | Path] = (),
) -> Path:
    """A one-panel PNG: the map (mm axes), the samples, the boundary and the truth,
    written atomically (:func:`palpate.runs.outputs.atomic_output`; never onto a file of
    ``protect``, e.g. the session log's files)."""
    from palpate.plots import _draw_geometry, plot_map, subplots

    fig, ax = subplots(1, 1, figsize=(7, 4.6), constrained_layout=True)
    plot_map(ax, workspace, np.asarray(mu), title=title or "stiffness map", colorbar_label="reading")
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    kw: dict[str, Any] = {"ms": 1.2 if len(p) > 2000 else 2.5}
    ax.plot(p[:, 0] * 1e3, p[:, 1] * 1e3, ".", color="k", alpha=0.5, label=f"{len(p)} samples", **kw)
    if boundary is not None:
        _draw_geometry(ax, boundary, color="r", lw=1.4, label="estimated boundary")
    if truth is not None:
        _draw_geometry(ax, truth.geometry, color="w", lw=1.2, ls="--", label="true boundary")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.7)
    out = Path(path)
    with atomic_output(out, protect=protect) as tmp:  # a missing directory is an error
        fig.savefig(tmp, dpi=120, format=out.suffix.lstrip(".") or "png")
    return out
