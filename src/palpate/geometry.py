"""The search region and tumor shapes.

All coordinates are in metres, in the 2D tissue-surface frame: ``x`` along the first
axis of the workspace (the axis the eq. 3.4 bias grows along) and ``y`` along the second.
Shapes are shapely geometries wrapped in :class:`Shape`, which adds the signed distance
of eq. 3.4 (positive inside the tumor).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import shapely.affinity
import shapely.geometry
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import LineString, MultiPolygon, Point, Polygon, box
from shapely.geometry.base import BaseGeometry

from palpate.errors import GeometryError

__all__ = [
    "Workspace",
    "Shape",
    "thesis_workspace",
    "as_points",
]

#: Segments per quarter circle used for round shapes: the disk's polygon area then
#: differs from the circle's by less than 2e-5 (relative).
QUAD_SEGS = 128


def as_points(points: ArrayLike, *, name: str = "points") -> NDArray[np.float64]:
    """Return ``points`` as a finite ``(m, 2)`` float64 array, or raise ``GeometryError``."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == 2:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise GeometryError(f"{name} must be an (m, 2) array of x, y in metres; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise GeometryError(f"{name} must be finite; row {bad} is {arr[bad].tolist()}")
    return arr


@dataclass(frozen=True)
class Workspace:
    """A rectangular search region on the tissue surface with its candidate grid.

    Parameters
    ----------
    width, height:
        Extent along x and y, metres (> 0).
    origin:
        The (x, y) of the lower-left corner, metres.
    nx, ny:
        Candidate grid size along x and y (the thesis uses 200 x 200). Grid points are
        cell centres, so no candidate lies on the border.
    """

    width: float
    height: float
    origin: tuple[float, float] = (0.0, 0.0)
    nx: int = 200
    ny: int = 200

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise GeometryError(f"Workspace.{name} must be a positive finite length in metres; got {v!r}")
            if v > 2.0:
                raise GeometryError(
                    f"Workspace.{name} = {v!r} m is larger than 2 m: palpate works in metres, "
                    "was this given in millimetres?"
                )
        for name in ("nx", "ny"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise GeometryError(f"Workspace.{name} must be an integer >= 1; got {v!r}")
        if len(self.origin) != 2 or not all(math.isfinite(float(o)) for o in self.origin):
            raise GeometryError(f"Workspace.origin must be a finite (x, y) pair; got {self.origin!r}")
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    @property
    def area(self) -> float:
        """Area of the search region, m^2."""
        return self.width * self.height

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax), metres."""
        x0, y0 = self.origin
        return (x0, y0, x0 + self.width, y0 + self.height)

    @property
    def polygon(self) -> Polygon:
        """The region as a shapely box."""
        return box(*self.bounds)

    @cached_property
    def axes(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Grid coordinates along x (nx,) and y (ny,), metres (cell centres)."""
        x0, y0, x1, y1 = self.bounds
        dx = self.width / self.nx
        dy = self.height / self.ny
        return (
            np.linspace(x0 + dx / 2, x1 - dx / 2, self.nx),
            np.linspace(y0 + dy / 2, y1 - dy / 2, self.ny),
        )

    @cached_property
    def grid(self) -> NDArray[np.float64]:
        """Candidate points, ``(ny * nx, 2)``, metres, row-major in y (index = iy * nx + ix)."""
        xs, ys = self.axes
        gx, gy = np.meshgrid(xs, ys)
        g = np.column_stack([gx.ravel(), gy.ravel()])
        g.setflags(write=False)
        return g

    @property
    def cell_area(self) -> float:
        """Area represented by one candidate point, m^2."""
        return self.area / (self.nx * self.ny)

    def contains(self, points: ArrayLike, *, tol: float = 0.0) -> NDArray[np.bool_]:
        """Whether each of ``points`` (m, 2) lies in the closed region, within ``tol`` metres."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        x0, y0, x1, y1 = self.bounds
        return (
            (p[:, 0] >= x0 - tol)
            & (p[:, 0] <= x1 + tol)
            & (p[:, 1] >= y0 - tol)
            & (p[:, 1] <= y1 + tol)
        )

    def normalized(self, points: ArrayLike) -> NDArray[np.float64]:
        """Map points (m, 2) to [0, 1]^2 over the region."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        x0, y0, _, _ = self.bounds
        return np.column_stack([(p[:, 0] - x0) / self.width, (p[:, 1] - y0) / self.height])

    def with_grid(self, nx: int, ny: int) -> Workspace:
        """The same region with another candidate grid."""
        return Workspace(self.width, self.height, self.origin, nx, ny)

    def to_dict(self) -> dict[str, Any]:
        return {"width": self.width, "height": self.height, "origin": list(self.origin), "nx": self.nx, "ny": self.ny}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Workspace:
        o = d.get("origin", (0.0, 0.0))
        return cls(float(d["width"]), float(d["height"]), (float(o[0]), float(o[1])), int(d.get("nx", 200)), int(d.get("ny", 200)))


@dataclass(frozen=True, eq=False)
class Shape:
    """A tumor footprint on the tissue surface: a valid, non-empty shapely (Multi)Polygon.

    ``name`` is a label used in reports. Build one with the class methods
    (:meth:`disk`, :meth:`horseshoe`, :meth:`ellipse`, :meth:`rectangle`,
    :meth:`from_wkt`, :meth:`from_geojson`, :meth:`from_mask_image`) or from any shapely
    polygon.
    """

    geometry: BaseGeometry
    name: str = "shape"
    _prepared: bool = field(default=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        g = self.geometry
        if not isinstance(g, Polygon | MultiPolygon):
            raise GeometryError(f"a tumor shape must be a Polygon or MultiPolygon; got {g.geom_type}")
        if g.is_empty or g.area <= 0:
            raise GeometryError(f"tumor shape {self.name!r} is empty (area {g.area!r} m^2)")
        if not g.is_valid:
            fixed = shapely.make_valid(g)
            polys = [p for p in getattr(fixed, "geoms", [fixed]) if isinstance(p, Polygon | MultiPolygon)]
            if not polys:
                raise GeometryError(f"tumor shape {self.name!r} is invalid: {shapely.is_valid_reason(g)}")
            object.__setattr__(self, "geometry", shapely.unary_union(polys))
        shapely.prepare(self.geometry)

    # --- constructors -------------------------------------------------------------
    @classmethod
    def disk(cls, center: tuple[float, float], *, area: float | None = None, radius: float | None = None, name: str = "disk") -> Shape:
        """A circular disk given by its ``area`` (m^2) or ``radius`` (m)."""
        if (area is None) == (radius is None):
            raise GeometryError("give exactly one of area= or radius= for a disk")
        r = math.sqrt(area / math.pi) if area is not None else float(radius)  # type: ignore[arg-type]
        if not (math.isfinite(r) and r > 0):
            raise GeometryError(f"disk radius must be positive; got {r!r} m")
        geom = Point(center).buffer(r, quad_segs=QUAD_SEGS)
        # Scale so the polygon's area is the circle's area exactly.
        target = math.pi * r * r
        geom = shapely.affinity.scale(geom, math.sqrt(target / geom.area), math.sqrt(target / geom.area), origin=center)
        return cls(geom, name)

    @classmethod
    def ellipse(cls, center: tuple[float, float], semi_axes: tuple[float, float], *, angle_deg: float = 0.0, name: str = "ellipse") -> Shape:
        """An ellipse with semi-axes (a, b) in metres, rotated by ``angle_deg`` counter-clockwise."""
        a, b = semi_axes
        if not (a > 0 and b > 0):
            raise GeometryError(f"ellipse semi-axes must be positive; got {semi_axes!r}")
        geom = Point(0, 0).buffer(1.0, quad_segs=QUAD_SEGS)
        geom = shapely.affinity.scale(geom, a, b, origin=(0, 0))
        geom = shapely.affinity.rotate(geom, angle_deg, origin=(0, 0))
        geom = shapely.affinity.translate(geom, *center)
        return cls(geom, name)

    @classmethod
    def rectangle(cls, center: tuple[float, float], size: tuple[float, float], *, angle_deg: float = 0.0, name: str = "rectangle") -> Shape:
        """A (rotated) rectangle of ``size`` (w, h) metres centred at ``center``."""
        w, h = size
        if not (w > 0 and h > 0):
            raise GeometryError(f"rectangle size must be positive; got {size!r}")
        geom = box(-w / 2, -h / 2, w / 2, h / 2)
        geom = shapely.affinity.rotate(geom, angle_deg, origin=(0, 0))
        return cls(shapely.affinity.translate(geom, *center), name)

    @classmethod
    def horseshoe(
        cls,
        center: tuple[float, float],
        *,
        area: float = 1.26e-4,
        arm_width: float = 4.9e-3,
        sweep_deg: float = 240.0,
        opening_deg: float = 180.0,
        name: str = "horseshoe",
    ) -> Shape:
        """A horseshoe: a circular arc swept by a disk of diameter ``arm_width`` (rounded ends).

        The arc spans ``sweep_deg`` degrees, its gap faces ``opening_deg`` (180 = towards
        -x) and its radius is solved so that the area is ``area`` m^2 (the thesis's
        horseshoe is 1.26 cm^2; its arm width of 4.9 mm is from ``DESIGN.md``). The
        shape's bounding-box centre is placed at ``center``.
        """
        if not (area > 0 and arm_width > 0 and 0 < sweep_deg < 360):
            raise GeometryError(f"horseshoe needs area > 0, arm_width > 0 and 0 < sweep_deg < 360; got {area!r}, {arm_width!r}, {sweep_deg!r}")

        def build(radius: float) -> BaseGeometry:
            start = math.radians(opening_deg + (360 - sweep_deg) / 2)
            t = np.linspace(start, start + math.radians(sweep_deg), 721)
            arc = LineString(np.column_stack([radius * np.cos(t), radius * np.sin(t)]))
            return arc.buffer(arm_width / 2, quad_segs=QUAD_SEGS)

        lo, hi = arm_width / 2 * 1.0001, 1.0
        if build(lo).area > area:
            raise GeometryError(f"a horseshoe of arm width {arm_width} m cannot have an area as small as {area} m^2")
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if build(mid).area < area:
                lo = mid
            else:
                hi = mid
        geom = build(0.5 * (lo + hi))
        minx, miny, maxx, maxy = geom.bounds
        geom = shapely.affinity.translate(geom, center[0] - (minx + maxx) / 2, center[1] - (miny + maxy) / 2)
        return cls(geom, name)

    @classmethod
    def from_wkt(cls, text: str, *, name: str = "wkt", scale: float = 1.0) -> Shape:
        """Parse a WKT polygon; ``scale`` converts its units to metres (1e-3 for mm)."""
        import warnings

        try:
            with warnings.catch_warnings():  # NaN coordinates warn here; they are refused below
                warnings.simplefilter("ignore", RuntimeWarning)
                geom = shapely.from_wkt(text)
        except Exception as exc:  # shapely raises GEOSException
            raise GeometryError(f"could not parse WKT {text[:60]!r}...: {exc}") from exc
        return cls(shapely.affinity.scale(_checked_polygon(geom, name), scale, scale, origin=(0, 0)), name)

    @classmethod
    def from_geojson(cls, data: str | dict[str, Any], *, name: str = "geojson", scale: float = 1.0) -> Shape:
        """Parse a GeoJSON Polygon/MultiPolygon, Feature or FeatureCollection (first polygon)."""
        try:
            obj = json.loads(data) if isinstance(data, str) else data
        except json.JSONDecodeError as exc:
            raise GeometryError(f"GeoJSON {name!r} is not valid JSON: {exc}") from exc
        except RecursionError:
            raise GeometryError(f"GeoJSON {name!r} is nested too deeply") from None

        def kind(o: Any) -> Any:
            if not isinstance(o, dict):
                raise GeometryError(f"GeoJSON {name!r}: expected an object with a 'type'; got {type(o).__name__}")
            return o.get("type")

        if kind(obj) == "FeatureCollection":
            feats = obj.get("features") or []
            if not isinstance(feats, list) or not feats:
                raise GeometryError("GeoJSON FeatureCollection has no features")
            obj = feats[0]
        if kind(obj) == "Feature":
            obj = obj.get("geometry") or {}
        if kind(obj) not in ("Polygon", "MultiPolygon"):
            raise GeometryError(f"GeoJSON {name!r}: a tumor is a Polygon or MultiPolygon; got {obj.get('type')!r}")
        try:
            geom = shapely.geometry.shape(obj)
        except Exception as exc:
            raise GeometryError(f"could not read GeoJSON geometry: {exc}") from exc
        return cls(shapely.affinity.scale(_checked_polygon(geom, name), scale, scale, origin=(0, 0)), name)

    @classmethod
    def from_mask_image(
        cls,
        path: str | Path,
        workspace: Workspace,
        *,
        colour: tuple[int, int, int] | None = None,
        tolerance: float = 60.0,
        name: str | None = None,
    ) -> Shape:
        """Segment the tumor from a top-view image that spans ``workspace`` exactly.

        Pixels whose RGB colour is within ``tolerance`` (Euclidean, 0-255 units) of
        ``colour`` are tumor. Without ``colour`` the tumor is taken to be the strongly
        saturated pixels (``max(rgb) - min(rgb) > tolerance``), which fits a coloured
        inclusion in white silicone. The largest connected region is returned; the image's
        top row is the workspace's maximum y.
        """
        from PIL import Image, UnidentifiedImageError

        p = Path(path)
        mask_image_size(p)  # the file and its pixel count, before any pixel is decoded
        try:
            with Image.open(p) as im:
                rgb = np.asarray(im.convert("RGB"), dtype=np.uint8)
        except (OSError, UnidentifiedImageError, Image.DecompressionBombError, SyntaxError, ValueError) as exc:
            raise GeometryError(f"could not read mask image {str(p)!r}: {exc}") from exc
        if colour is None:
            mask = (rgb.max(axis=2).astype(np.int16) - rgb.min(axis=2)) > tolerance
        else:
            diff = rgb.astype(np.float32) - np.asarray(colour, dtype=np.float32)
            mask = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff)) < tolerance
        if not mask.any():
            raise GeometryError(f"no tumor pixels found in {str(p)!r} (colour={colour}, tolerance={tolerance})")
        geom = _mask_to_polygon(mask, workspace)
        return cls(geom, name or p.stem)

    # --- queries -----------------------------------------------------------------
    @property
    def area(self) -> float:
        """Area, m^2."""
        return float(self.geometry.area)

    @property
    def boundary(self) -> BaseGeometry:
        return self.geometry.boundary

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether each point (m, 2) lies inside (boundary included)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return shapely.intersects_xy(self.geometry, p[:, 0], p[:, 1])

    def signed_distance(self, points: ArrayLike) -> NDArray[np.float64]:
        """Signed distance (m,) in metres from each point to the boundary; positive inside."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        d = shapely.distance(self.boundary, shapely.points(p))
        return np.where(self.contains(p), d, -d)

    def within(self, workspace: Workspace) -> bool:
        return bool(workspace.polygon.covers(self.geometry))

    def require_within(self, workspace: Workspace) -> Shape:
        """Return self, or raise ``GeometryError`` if the shape leaves the workspace."""
        if not self.within(workspace):
            b = tuple(round(v * 1e3, 2) for v in self.geometry.bounds)
            w = tuple(round(v * 1e3, 2) for v in workspace.bounds)
            raise GeometryError(
                f"tumor {self.name!r} (bounds {b} mm) is not inside the workspace (bounds {w} mm); "
                "move it, or check its units (metres expected)"
            )
        return self

    def translated(self, dx: float, dy: float) -> Shape:
        return Shape(shapely.affinity.translate(self.geometry, dx, dy), self.name)

    def to_wkt(self) -> str:
        return str(shapely.to_wkt(self.geometry, rounding_precision=9))


def mask_image_size(path: str | Path) -> tuple[int, int]:
    """Width and height (pixels) of a mask image, from its header only; refuses a file
    that is not regular or too large, and an image whose pixels would not fit the memory
    budget (palpate.limits), before any pixel is decoded."""
    import warnings

    from PIL import Image, UnidentifiedImageError

    from palpate.limits import BYTES_PER_PIXEL, check_file, check_image_pixels, memory_budget, mib

    p = Path(path)
    check_file(p, "image", what="mask image")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(p) as im:
                w_px, h_px = im.size
    except Image.DecompressionBombError as exc:
        most = memory_budget() // BYTES_PER_PIXEL
        raise GeometryError(f"mask image {str(p)!r} has over {2 * (Image.MAX_IMAGE_PIXELS or 0) / 1e6:.0f} Mpx "
                            f"(refused as a decompression bomb); at most {most / 1e6:.1f} Mpx fit the "
                            f"{mib(memory_budget())} memory budget") from exc
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as exc:
        raise GeometryError(f"could not read mask image {str(p)!r}: {exc}") from exc
    check_image_pixels(w_px, h_px, path=p)
    return int(w_px), int(h_px)


def _checked_polygon(geom: BaseGeometry, name: str) -> BaseGeometry:
    """``geom`` read from a user's file, refused unless it is a valid polygon with finite
    coordinates (a self-intersecting ring is an error, never repaired to another area)."""
    if not isinstance(geom, Polygon | MultiPolygon):
        raise GeometryError(f"tumor {name!r} must be a Polygon or MultiPolygon; got {geom.geom_type}")
    if not np.isfinite(shapely.get_coordinates(geom)).all():
        raise GeometryError(f"tumor {name!r} has a coordinate that is NaN or infinite")
    if geom.is_empty:
        raise GeometryError(f"tumor {name!r} is empty")
    if not geom.is_valid:
        raise GeometryError(f"tumor {name!r} is not a valid polygon ({shapely.is_valid_reason(geom)}); "
                            "fix the outline (palpate does not repair it to another area)")
    return geom


def _mask_to_polygon(mask: NDArray[np.bool_], workspace: Workspace) -> BaseGeometry:
    """Largest polygon of a boolean image (rows top to bottom) mapped onto ``workspace``."""
    import contourpy

    h, w = mask.shape
    x0, y0, x1, y1 = workspace.bounds
    # Pixel centres; flip rows so that row 0 (top) is the largest y.
    xs = np.linspace(x0 + (x1 - x0) / (2 * w), x1 - (x1 - x0) / (2 * w), w)
    ys = np.linspace(y1 - (y1 - y0) / (2 * h), y0 + (y1 - y0) / (2 * h), h)[::-1]
    z = np.pad(mask[::-1].astype(np.float64), 1)
    xs = np.concatenate([[xs[0] - (xs[1] - xs[0])], xs, [xs[-1] + (xs[1] - xs[0])]])
    ys = np.concatenate([[ys[0] - (ys[1] - ys[0])], ys, [ys[-1] + (ys[1] - ys[0])]])
    gen = contourpy.contour_generator(xs, ys, z, fill_type=contourpy.FillType.OuterOffset)
    polys = _filled_to_polygons(gen.filled(0.5, 2.0))
    if not polys:
        raise GeometryError("the mask image has no closed tumor region")
    largest = max(polys, key=lambda g: g.area)
    return largest.intersection(workspace.polygon)


def _filled_to_polygons(filled: Any) -> list[Polygon]:
    """Convert contourpy ``FillType.OuterOffset`` output to shapely polygons (holes kept)."""
    points_list, offsets_list = filled
    out: list[Polygon] = []
    for pts, offs in zip(points_list, offsets_list, strict=True):
        rings = [pts[offs[i] : offs[i + 1]] for i in range(len(offs) - 1)]
        rings = [r for r in rings if len(r) >= 4]
        if not rings:
            continue
        poly = Polygon(rings[0], rings[1:])
        if not poly.is_valid:
            poly = shapely.make_valid(poly)
            out.extend(g for g in getattr(poly, "geoms", [poly]) if isinstance(g, Polygon) and g.area > 0)
        elif poly.area > 0:
            out.append(poly)
    return out


def thesis_workspace(*, nx: int = 200, ny: int = 200) -> Workspace:
    """The simulation region of thesis section 3.4: 5 cm along x by 2.5 cm along y."""
    return Workspace(0.05, 0.025, (0.0, 0.0), nx, ny)
