"""A stored session's results as files other tools read: shapes and maps.

* the estimated boundary ``{mu > h}`` and, for an adaptive run, the confident sets
  (:func:`palpate.gpas.confidence.posterior_confident_sets`: ``inside``, ``outside`` and
  the ``margin`` between them) as **GeoJSON** (a FeatureCollection, one Feature per
  shape, its ``name`` in the properties) or **WKT** (a CSV with columns ``name``,
  ``frame``, ``units``, ``wkt``: what QGIS's delimited-text layer and
  ``shapely.from_wkt`` read);
* the stiffness mean and sigma maps on the candidate grid as **.npz** (arrays ``mean``
  and ``sigma`` (ny, nx), axes ``u_mm`` (nx,) and ``v_mm`` (ny,), ``level``) or
  **NetCDF** (netCDF3 through xarray's scipy engine, where xarray is installed).

Shapes come in one of two frames: ``tissue`` (u, v in millimetres on the registered
tissue plane, the session's own coordinates) or ``robot`` (x, y, z in millimetres in
the robot frame: each vertex put on the registered plane, :class:`TissuePlane.to_robot`;
the phantom's plane when the log has none). Every file is written to a temporary file
next to it and moved into place (``os.replace``), so a reader never sees half a file.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from shapely.geometry import (
    GeometryCollection,
    LineString,
    MultiLineString,
    MultiPolygon,
    Polygon,
    mapping,
)
from shapely.geometry.base import BaseGeometry

from palpate.errors import ConfigError, NoContrastError, StoreError
from palpate.geometry import Workspace
from palpate.runs.outputs import atomic_output
from palpate.runs.spec import RunSpec
from palpate.runs.store import SessionStore
from palpate.tissue.plane import TissuePlane

__all__ = ["SessionOutputs", "session_outputs", "shapes_in_frame", "write_geojson", "write_wkt", "write_npz",
           "write_netcdf", "write_output", "FORMATS", "Frame"]

F64 = NDArray[np.float64]
Frame = Literal["tissue", "robot"]
#: The formats of :func:`write_output`.
FORMATS = ("geojson", "wkt", "npz", "netcdf")


@dataclass(frozen=True)
class SessionOutputs:
    """What a session's exports hold: ``shapes`` by name (shapely, tissue metres),
    ``mean`` and ``sigma`` (ny * nx,) on ``workspace``'s grid (``sigma`` None for a
    raster), the boundary ``level``, the registered ``plane``, the confident sets'
    ``delta`` (None without them) and the ``session`` id."""

    session: str
    workspace: Workspace
    plane: TissuePlane
    shapes: dict[str, BaseGeometry]
    mean: F64
    sigma: F64 | None
    level: float
    delta: float | None


def _plane(info: Any, spec: RunSpec) -> TissuePlane:
    p = info.plane
    if isinstance(p, dict) and {"origin", "x_axis", "normal"} <= set(p):
        return TissuePlane.from_dict(p)
    return spec.phantom.plane()


def session_outputs(store: SessionStore, session_id: str, *, delta: float = 0.05) -> SessionOutputs:
    """The shapes and maps of stored session ``session_id`` (adaptive: replayed from the
    log, with the confident sets at ``1 - delta``; raster: the samples' Delaunay map)."""
    info = store.info(session_id)
    if info.kind not in ("adaptive", "raster"):
        raise StoreError(f"session {session_id} is a {info.kind!r} session; exports cover adaptive and raster runs")
    if info.n_measurements == 0:
        raise StoreError(f"session {session_id} has no measurements yet: nothing to export")
    spec = RunSpec.from_dict(info.spec)
    ws = spec.workspace()
    plane = _plane(info, spec)
    if info.kind == "adaptive":
        from palpate.runs.runner import replay

        sess = replay(store, session_id)
        mean = np.asarray(sess.mean_for_level(), dtype=np.float64)
        sigma = np.asarray(sess.gp.grid_std, dtype=np.float64)
        try:
            level = sess.level()
            shapes: dict[str, BaseGeometry] = {"boundary": sess.region()}
        except NoContrastError as exc:
            raise StoreError(f"session {session_id}: no boundary to export ({exc})") from exc
        cs = sess.confident_sets(delta=delta, rng=0)
        shapes.update(inside=cs.inside, outside=cs.outside, margin=cs.margin)
        return SessionOutputs(session_id, ws, plane, shapes, mean, sigma, float(level), float(delta))
    from palpate.gpas.boundary import implicit_level
    from palpate.runs.maps import delaunay_map, map_region

    a = store.arrays(session_id)
    ok = a["valid"] > 0
    mean = np.asarray(delaunay_map(np.column_stack([a["u"], a["v"]])[ok], a["value"][ok], ws), dtype=np.float64)
    alpha = spec.session.level.alpha
    shapes = {"boundary": map_region(mean, ws, alpha)}
    return SessionOutputs(session_id, ws, plane, shapes, mean, None, float(implicit_level(mean, alpha)), None)


def shapes_in_frame(out: SessionOutputs, frame: Frame) -> dict[str, BaseGeometry]:
    """``out``'s shapes in millimetres: ``tissue`` (u, v) or ``robot`` (x, y, z on the
    registered plane)."""
    if frame == "tissue":
        def f(uv: F64) -> F64:
            return uv[:, :2] * 1e3
    elif frame == "robot":
        plane = out.plane

        def f(uv: F64) -> F64:
            return plane.to_robot(uv[:, :2], 0.0) * 1e3
    else:
        raise ConfigError(f"frame must be 'tissue' or 'robot'; got {frame!r}")
    return {k: _map_coords(g, f) for k, g in out.shapes.items()}


def _map_coords(g: BaseGeometry, f: Callable[[F64], F64]) -> BaseGeometry:
    """``g`` with every vertex (m, 2) mapped by ``f`` (to (m, 2) or (m, 3))."""
    if g.is_empty:
        return g
    if isinstance(g, Polygon):
        return Polygon(f(np.asarray(g.exterior.coords)), [f(np.asarray(r.coords)) for r in g.interiors])
    if isinstance(g, MultiPolygon):
        return MultiPolygon([_map_coords(p, f) for p in g.geoms])
    if isinstance(g, LineString):
        return LineString(f(np.asarray(g.coords)))
    if isinstance(g, GeometryCollection | MultiLineString):
        return GeometryCollection([_map_coords(p, f) for p in g.geoms])
    raise ConfigError(f"cannot export a {g.geom_type} shape")


def _atomic(path: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, then move it into place
    (:func:`palpate.runs.outputs.atomic_output`)."""
    with atomic_output(path) as tmp:
        write(tmp)


def _props(out: SessionOutputs, name: str, frame: Frame) -> dict[str, Any]:
    d: dict[str, Any] = {"name": name, "session": out.session, "frame": frame, "units": "mm", "level": out.level}
    if out.delta is not None and name != "boundary":
        d["confidence"] = 1.0 - out.delta
    return d


def geojson(out: SessionOutputs, frame: Frame = "tissue") -> dict[str, Any]:
    """The GeoJSON FeatureCollection of ``out``'s shapes in ``frame`` (mm)."""
    feats = [{"type": "Feature", "properties": _props(out, k, frame), "geometry": mapping(g)}
             for k, g in shapes_in_frame(out, frame).items()]
    return {"type": "FeatureCollection", "features": feats}


def write_geojson(out: SessionOutputs, path: Path, *, frame: Frame = "tissue") -> None:
    """Write :func:`geojson` to ``path``."""
    text = json.dumps(geojson(out, frame))
    _atomic(path, lambda p: p.write_text(text, encoding="utf-8"))


def write_wkt(out: SessionOutputs, path: Path, *, frame: Frame = "tissue") -> None:
    """Write ``out``'s shapes in ``frame`` as a CSV of ``name, frame, units, wkt``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name", "frame", "units", "wkt"])
    for k, g in shapes_in_frame(out, frame).items():
        w.writerow([k, frame, "mm", g.wkt])
    text = buf.getvalue()
    _atomic(path, lambda p: p.write_text(text, encoding="utf-8"))


def _grids(out: SessionOutputs) -> dict[str, Any]:
    ws = out.workspace
    xs, ys = ws.axes
    d: dict[str, Any] = {"u_mm": xs * 1e3, "v_mm": ys * 1e3, "mean": out.mean.reshape(ws.ny, ws.nx)}
    if out.sigma is not None:
        d["sigma"] = out.sigma.reshape(ws.ny, ws.nx)
    return d


def write_npz(out: SessionOutputs, path: Path) -> None:
    """Write the maps as ``.npz``: ``mean``, ``sigma`` (ny, nx), ``u_mm``, ``v_mm``,
    ``level``, and the plane (``plane_origin_m``, ``plane_x_axis``, ``plane_normal``)."""
    arrays = {**_grids(out), "level": np.float64(out.level), "plane_origin_m": out.plane.origin,
              "plane_x_axis": out.plane.x_axis, "plane_normal": out.plane.normal}

    def write(p: Path) -> None:
        with open(p, "wb") as fh:
            np.savez(fh, **arrays)

    _atomic(path, write)


def write_netcdf(out: SessionOutputs, path: Path) -> None:
    """Write the maps as NetCDF (netCDF3, xarray's scipy engine): variables ``mean`` and
    ``sigma`` over ``v_mm`` x ``u_mm``; ConfigError where xarray or scipy's writer is missing."""
    try:
        import xarray as xr
    except ImportError as exc:
        raise ConfigError(f"NetCDF export needs xarray ({exc}); use --format npz") from exc
    g = _grids(out)
    data = {k: (("v_mm", "u_mm"), g[k]) for k in ("mean", "sigma") if k in g}
    ds = xr.Dataset(data, coords={"u_mm": g["u_mm"], "v_mm": g["v_mm"]},
                    attrs={"session": out.session, "level": out.level, "units_uv": "mm",
                           "plane_origin_m": out.plane.origin.tolist(), "plane_x_axis": out.plane.x_axis.tolist(),
                           "plane_normal": out.plane.normal.tolist()})
    _atomic(path, lambda p: ds.to_netcdf(p, engine="scipy", format="NETCDF3_64BIT"))


def write_output(out: SessionOutputs, fmt: str, path: Path, *, frame: Frame = "tissue") -> None:
    """Write ``out`` as ``fmt`` (:data:`FORMATS`) to ``path``; the maps' formats take no
    frame (they are on the tissue grid)."""
    if fmt == "geojson":
        write_geojson(out, path, frame=frame)
    elif fmt == "wkt":
        write_wkt(out, path, frame=frame)
    elif fmt in ("npz", "netcdf"):
        if frame != "tissue":
            raise ConfigError(f"the {fmt} maps are on the tissue grid (u, v mm); --frame robot is for the shapes")
        (write_npz if fmt == "npz" else write_netcdf)(out, path)
    else:
        raise ConfigError(f"unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")
