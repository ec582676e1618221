"""One registry of every named tumor shape (phantom): a new shape is one entry.

Every shape is built in a given workspace (default: the thesis's 5 x 2.5 cm search area,
:func:`palpate.geometry.thesis_workspace`), centred unless stated:

* ``disk``: the thesis's circular tumor, 1.23 cm^2;
* ``horseshoe``: the thesis's horseshoe, 1.26 cm^2, a 240 degree arc swept by a 4.9 mm
  disk;
* ``ellipse``: semi-axes 9 x 4 mm, rotated 30 degrees (elongated, convex);
* ``rectangle``: 14 x 6 mm, rotated 20 degrees (straight edges and corners);
* ``cross``: a plus sign of two 16 x 5 mm bars (non-convex, four concave corners);
* ``kidney``: a disk of radius 6.5 mm with a disk of radius 4 mm bitten out of one side
  (non-convex, smooth);
* ``small-edge``: a disk of radius 2.5 mm (0.2 cm^2) 1 mm from the workspace's lower-left
  border (small, near an edge);
* ``two-disks``: two disks of radius 3.5 mm, 14 mm apart (two components);
* ``rectangle-disk``: the ``rectangle`` and a disk of radius 3 mm 6 mm from the upper-right
  corner (two components, one of them the smallest size the coverage rule is asked to
  find);
* ``horseshoe-disk``: the thesis's horseshoe and a disk of radius 3 mm 6 mm from the
  lower-right corner.

The physical protocol's phantoms (thesis section 3.5, Table 3.2) are a second, typed
table, :data:`PHYSICAL_PHANTOMS`: the 1.84 cm^2 disk and the 3.84 cm^2 horseshoe, centred in
the 5.4 x 4.9 cm region.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import shapely
from shapely.geometry import Point
from shapely.geometry.base import BaseGeometry

from palpate.errors import ConfigError
from palpate.geometry import Shape, Workspace, thesis_workspace

__all__ = [
    "Phantom",
    "PHANTOMS",
    "THESIS_TUMORS",
    "phantom",
    "phantom_names",
    "thesis_disk",
    "thesis_horseshoe",
    "PhysicalPhantom",
    "PHYSICAL_PHANTOMS",
    "physical_phantom",
]


def _centre(ws: Workspace) -> tuple[float, float]:
    x0, y0, x1, y1 = ws.bounds
    return (x0 + x1) / 2, (y0 + y1) / 2


def thesis_disk(workspace: Workspace | None = None) -> Shape:
    """The thesis's circular disk tumor (1.23 cm^2), centred in the workspace."""
    return Shape.disk(_centre(workspace or thesis_workspace()), area=1.23e-4, name="disk")


def thesis_horseshoe(workspace: Workspace | None = None) -> Shape:
    """The thesis's horseshoe tumor (1.26 cm^2, 4.9 mm arms), centred in the workspace."""
    return Shape.horseshoe(_centre(workspace or thesis_workspace()), area=1.26e-4, name="horseshoe")


def _ellipse(ws: Workspace) -> Shape:
    cx, cy = _centre(ws)
    return Shape.ellipse((cx + 2e-3, cy), (9e-3, 4e-3), angle_deg=30.0, name="ellipse")


def _rectangle(ws: Workspace) -> Shape:
    cx, cy = _centre(ws)
    return Shape.rectangle((cx - 3e-3, cy + 1e-3), (14e-3, 6e-3), angle_deg=20.0, name="rectangle")


def _cross(ws: Workspace) -> Shape:
    cx, cy = _centre(ws)
    a = Shape.rectangle((cx, cy), (16e-3, 5e-3)).geometry
    b = Shape.rectangle((cx, cy), (5e-3, 16e-3)).geometry
    return Shape(shapely.unary_union([a, b]), "cross")


def _kidney(ws: Workspace) -> Shape:
    cx, cy = _centre(ws)
    g = Point(cx, cy).buffer(6.5e-3, quad_segs=128).difference(Point(cx + 7e-3, cy).buffer(4e-3, quad_segs=128))
    return Shape(g, "kidney")


def _small_edge(ws: Workspace) -> Shape:
    x0, y0, _, _ = ws.bounds
    return Shape.disk((x0 + 3.5e-3, y0 + 3.5e-3), radius=2.5e-3, name="small-edge")


def _two_disks(ws: Workspace) -> Shape:
    cx, cy = _centre(ws)
    g = shapely.unary_union([Point(cx - 7e-3, cy).buffer(3.5e-3, quad_segs=128),
                             Point(cx + 7e-3, cy + 2e-3).buffer(3.5e-3, quad_segs=128)])
    return Shape(g, "two-disks")


def _corner_disk(ws: Workspace, corner: str) -> BaseGeometry:
    x0, y0, x1, y1 = ws.bounds
    cx = x1 - 6e-3
    cy = y1 - 6e-3 if corner == "upper" else y0 + 6e-3
    return Point(cx, cy).buffer(3e-3, quad_segs=128)


def _rectangle_disk(ws: Workspace) -> Shape:
    return Shape(shapely.unary_union([_rectangle(ws).geometry, _corner_disk(ws, "upper")]), "rectangle-disk")


def _horseshoe_disk(ws: Workspace) -> Shape:
    return Shape(shapely.unary_union([thesis_horseshoe(ws).geometry, _corner_disk(ws, "lower")]), "horseshoe-disk")


@dataclass(frozen=True)
class Phantom:
    """A named tumor shape: ``build(workspace)`` places it in a workspace (metres)."""

    name: str
    description: str
    build: Callable[[Workspace], Shape]


PHANTOMS: Mapping[str, Phantom] = MappingProxyType({
    p.name: p
    for p in (
        Phantom("disk", "the thesis's disk, 1.23 cm^2, centred", thesis_disk),
        Phantom("horseshoe", "the thesis's horseshoe, 1.26 cm^2, 4.9 mm arms, centred", thesis_horseshoe),
        Phantom("ellipse", "9 x 4 mm semi-axes, rotated 30 degrees", _ellipse),
        Phantom("rectangle", "14 x 6 mm, rotated 20 degrees", _rectangle),
        Phantom("cross", "two 16 x 5 mm bars", _cross),
        Phantom("kidney", "a 6.5 mm disk with a 4 mm bite", _kidney),
        Phantom("small-edge", "a 2.5 mm disk 1 mm from the lower-left border", _small_edge),
        Phantom("two-disks", "two 3.5 mm disks, 14 mm apart", _two_disks),
        Phantom("rectangle-disk", "the rectangle and a 3 mm disk near the upper-right corner", _rectangle_disk),
        Phantom("horseshoe-disk", "the thesis's horseshoe and a 3 mm disk near the lower-right corner", _horseshoe_disk),
    )
})

#: The thesis's two tumors (its Table 3.1 columns).
THESIS_TUMORS = ("disk", "horseshoe")


def phantom_names() -> tuple[str, ...]:
    """Every registered name, the thesis's two first."""
    return tuple(PHANTOMS)


@functools.lru_cache(maxsize=64)
def phantom(name: str, workspace: Workspace | None = None) -> Shape:
    """The registered shape ``name`` placed in ``workspace`` (default: the thesis's), cached."""
    if name not in PHANTOMS:
        raise ConfigError(f"unknown tumor {name!r}; expected one of {', '.join(PHANTOMS)} (or a WKT/GeoJSON/PNG file)")
    return PHANTOMS[name].build(workspace or thesis_workspace()).require_within(workspace or thesis_workspace())


@dataclass(frozen=True)
class PhysicalPhantom:
    """A phantom of the physical protocol: a tumor of ``area`` m^2; a horseshoe also has
    ``arm_width`` m arms over a ``sweep_deg`` degree arc (``None`` for a disk)."""

    name: str
    description: str
    area: float
    arm_width: float | None = None
    sweep_deg: float | None = None

    def __post_init__(self) -> None:
        if not (self.area > 0):
            raise ConfigError(f"PhysicalPhantom {self.name!r}: area must be > 0 m^2; got {self.area!r}")
        if (self.arm_width is None) != (self.sweep_deg is None):
            raise ConfigError(f"PhysicalPhantom {self.name!r}: a horseshoe needs both arm_width and sweep_deg")

    def shape(self, workspace: Workspace, *, area: float | None = None, center: tuple[float, float] | None = None) -> Shape:
        """The tumor in ``workspace`` (metres): ``area`` m^2 (default: the phantom's) at
        ``center`` (default: the workspace's centre)."""
        c = center if center is not None else _centre(workspace)
        c = (float(c[0]), float(c[1]))
        a = float(self.area if area is None else area)
        if self.arm_width is None or self.sweep_deg is None:
            return Shape.disk(c, area=a, name=self.name)
        return Shape.horseshoe(c, area=a, arm_width=self.arm_width, sweep_deg=self.sweep_deg, name=self.name)


#: The physical protocol's phantoms. The horseshoe's proportions are read off the
#: phantom's top-view photograph (a thick kidney-shaped arc whose arms are about half as
#: wide as the shape): 12 mm arms over a 200 degree arc.
PHYSICAL_PHANTOMS: Mapping[str, PhysicalPhantom] = MappingProxyType({
    p.name: p
    for p in (
        PhysicalPhantom("disk", "the physical disk phantom, 1.84 cm^2", area=1.84e-4),
        PhysicalPhantom("horseshoe", "the physical horseshoe phantom, 3.84 cm^2, 12 mm arms over 200 degrees",
                        area=3.84e-4, arm_width=12e-3, sweep_deg=200.0),
    )
})


def physical_phantom(name: str) -> PhysicalPhantom:
    """The physical protocol's phantom ``name`` (``disk`` or ``horseshoe``)."""
    if name not in PHYSICAL_PHANTOMS:
        raise ConfigError(f"unknown physical phantom {name!r}; expected one of {', '.join(PHYSICAL_PHANTOMS)}")
    return PHYSICAL_PHANTOMS[name]
