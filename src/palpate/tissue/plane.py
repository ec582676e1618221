"""The tissue surface in the robot frame: a registered plane and the one SVD plane fit.

Tissue coordinates are 2D, metres, in the registered plane: ``u`` along the plane's x
axis from its origin, ``v`` along its y axis; ``depth`` is metres *below* the surface
(into the tissue, against the plane's outward normal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import DataError, GeometryError

__all__ = ["TissuePlane", "PlaneFit", "fit_plane"]

F64 = NDArray[np.float64]


def _unit(v: ArrayLike, name: str) -> F64:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not (math.isfinite(n) and n > 0):
        raise GeometryError(f"{name} must be a non-zero finite 3-vector; got {a.tolist()}")
    return a / n


@dataclass(frozen=True)
class TissuePlane:
    """A planar tissue surface in the robot frame.

    ``origin`` (3,) metres is tissue point (0, 0); ``x_axis`` (3,) the direction of ``u``
    (made orthogonal to ``normal``); ``normal`` (3,) points out of the tissue, toward the
    robot. ``y_axis = normal x x_axis``.
    """

    origin: F64
    x_axis: F64
    normal: F64

    def __post_init__(self) -> None:
        o = np.asarray(self.origin, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(o)):
            raise GeometryError(f"plane origin must be finite; got {o.tolist()}")
        n = _unit(self.normal, "normal")
        x = np.asarray(self.x_axis, dtype=np.float64).reshape(3)
        x = x - np.dot(x, n) * n
        x = _unit(x, "x_axis (after removing its normal component)")
        object.__setattr__(self, "origin", o)
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "x_axis", x)
        object.__setattr__(self, "_y", np.cross(n, x))

    @property
    def y_axis(self) -> F64:
        """``normal x x_axis`` (3,)."""
        return self._y  # type: ignore[attr-defined]

    def to_robot(self, uv: ArrayLike, depth: ArrayLike | float = 0.0) -> F64:
        """Robot-frame points (m, 3) for tissue points ``uv`` (m, 2) at ``depth`` (m,) metres."""
        p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        d = np.asarray(depth, dtype=np.float64).reshape(-1, 1)
        return self.origin + p[:, :1] * self.x_axis + p[:, 1:2] * self.y_axis - d * self.normal

    def to_tissue(self, points: ArrayLike) -> tuple[F64, F64]:
        """Tissue coordinates (m, 2) and depth below the surface (m,) of robot points (m, 3)."""
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.origin
        uv = np.column_stack([q @ self.x_axis, q @ self.y_axis])
        return uv, -(q @ self.normal)

    def to_dict(self) -> dict[str, Any]:
        return {"origin": self.origin.tolist(), "x_axis": self.x_axis.tolist(), "normal": self.normal.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TissuePlane:
        return cls(np.asarray(d["origin"]), np.asarray(d["x_axis"]), np.asarray(d["normal"]))

    @classmethod
    def tilted(cls, origin: ArrayLike, *, tilt_deg: float = 0.0, yaw_deg: float = 0.0) -> TissuePlane:
        """A plane through ``origin`` whose normal is +z tilted by ``tilt_deg`` about x,
        and whose x axis is +x turned by ``yaw_deg`` about z."""
        t, y = math.radians(tilt_deg), math.radians(yaw_deg)
        n = np.array([0.0, -math.sin(t), math.cos(t)])
        x = np.array([math.cos(y), math.sin(y), 0.0])
        return cls(np.asarray(origin, dtype=np.float64), x, n)


@dataclass(frozen=True)
class PlaneFit:
    """A plane ``normal . p = offset`` through contact points (metres).

    ``normal`` is a unit ``(3,)`` vector oriented with a non-negative z component;
    ``residual_rms_m`` / ``residual_max_m`` are the points' distances to the plane.
    """

    normal: tuple[float, float, float]
    offset_m: float
    centroid_m: tuple[float, float, float]
    residual_rms_m: float
    residual_max_m: float
    #: The points' principal directions, (3, 3) rows, the last the (unoriented) normal.
    axes: tuple[tuple[float, float, float], ...] = ()
    #: The singular values of the centred points, (3,) metres.
    singular_values: tuple[float, float, float] = (math.nan, math.nan, math.nan)

    def distance(self, points_m: ArrayLike) -> NDArray[np.float64]:
        """Signed distances, metres, of ``(n, 3)`` points to the plane (along ``normal``)."""
        p = np.atleast_2d(np.asarray(points_m, dtype=np.float64))
        return p @ np.asarray(self.normal) - self.offset_m

    def height(self, xy_m: ArrayLike) -> NDArray[np.float64]:
        """Plane ``z`` at ``(n, 2)`` points ``(x, y)``, metres (needs a non-vertical plane)."""
        q = np.atleast_2d(np.asarray(xy_m, dtype=np.float64))
        nx, ny, nz = self.normal
        if abs(nz) < 1e-12:
            raise DataError("the plane is vertical: z is not a function of (x, y)")
        return (self.offset_m - nx * q[:, 0] - ny * q[:, 1]) / nz


def fit_plane(points_m: ArrayLike) -> PlaneFit:
    """Least-squares (total least squares, SVD) plane through ``(m, 3)`` contacts, m >= 3.

    Four corner contacts are what the thesis uses on the dVRK; more points average the
    robot's positioning error.
    """
    p = np.asarray(points_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise DataError(f"plane registration needs an (m >= 3, 3) array, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise DataError("plane registration points must be finite")
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c, full_matrices=False)  # (n, 3): never the (n, n) U
    if s[1] <= 1e-9 * max(s[0], 1e-300):
        raise DataError("contact points are collinear: they do not define a plane")
    n = vt[2]
    if n[2] < 0:
        n = -n
    off = float(n @ c)
    r = (p - c) @ n
    return PlaneFit(
        (float(n[0]), float(n[1]), float(n[2])),
        off,
        (float(c[0]), float(c[1]), float(c[2])),
        float(np.sqrt(np.mean(r**2))),
        float(np.max(np.abs(r))),
        tuple((float(a[0]), float(a[1]), float(a[2])) for a in vt),
        (float(s[0]), float(s[1]), float(s[2])),
    )
