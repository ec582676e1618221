"""The tissue plane, the probe seam, and a simulated probe that reads a ``Tissue``.

Tissue coordinates are 2D, metres, in the registered plane: ``u`` along the plane's x
axis from its origin, ``v`` along its y axis; ``depth`` is metres *below* the surface
(into the tissue, against the plane's outward normal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError, GeometryError
from palpate.tissue.model import Tissue

__all__ = ["TissuePlane", "ProbeReading", "Sensor", "SimulatedProbe", "PROBE_NOISE", "CONTACT_THRESHOLD"]

F64 = NDArray[np.float64]

#: Baseline noise of the PALP probe's deflection (thesis Table 2.1), metres.
PROBE_NOISE = 12.9e-6
#: Contact threshold: 4 sigma above baseline, about 52 um (thesis section 2.1), metres.
CONTACT_THRESHOLD = 4 * PROBE_NOISE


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
class ProbeReading:
    """One probe sample: ``value`` the stiffness reading (the tissue's units, larger =
    stiffer), ``deflection`` the tip deflection in metres, ``raw`` the raw sample if the
    probe gives one (None otherwise)."""

    value: float
    deflection: float
    raw: float | None = None


@runtime_checkable
class Sensor(Protocol):
    """A palpation probe: ``read()`` one sample where the tool tip is now.

    ``key`` identifies the sample within a session; a simulated probe derives its noise
    from it, so a resumed session re-measures exactly; a real probe ignores it.
    """

    def read(self, *, key: int | None = None) -> ProbeReading: ...


class _HasTruePosition(Protocol):
    def true_position(self) -> F64: ...


class SimulatedProbe:
    """A probe on a :class:`~palpate.robot.sim.SimulatedRobot` reading a ``Tissue``.

    The reading is ``tissue.measure`` at the tip's true position projected on the
    phantom's ``plane`` (the tissue's own coordinates); the deflection is
    ``compliance * depth`` plus Gaussian noise of ``deflection_noise`` metres (12.9 um,
    the PALP probe's), and zero out of contact. ``seed`` and the sample ``key`` fix the
    noise of each sample.
    """

    def __init__(
        self,
        robot: _HasTruePosition,
        plane: TissuePlane,
        tissue: Tissue,
        *,
        compliance: float = 0.5,
        deflection_noise: float = PROBE_NOISE,
        seed: int = 0,
    ) -> None:
        if not (0 < compliance <= 1):
            raise ConfigError(f"compliance must be in (0, 1]; got {compliance!r}")
        if not (deflection_noise >= 0 and math.isfinite(deflection_noise)):
            raise ConfigError(f"deflection_noise must be >= 0 metres; got {deflection_noise!r}")
        self.robot = robot
        self.plane = plane
        self.tissue = tissue
        self.compliance = float(compliance)
        self.deflection_noise = float(deflection_noise)
        self.seed = int(seed)
        self._count = 0

    def read(self, *, key: int | None = None) -> ProbeReading:
        if key is None:
            key = 1_000_000_000 + self._count
        self._count += 1
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5A, int(key)]))
        uv, depth = self.plane.to_tissue(self.robot.true_position())
        d = float(depth[0])
        noise = float(rng.normal(0.0, self.deflection_noise)) if self.deflection_noise > 0 else 0.0
        if d <= 0:
            return ProbeReading(value=float("nan"), deflection=noise)
        value = float(self.tissue.measure(uv, rng)[0])
        return ProbeReading(value=value, deflection=self.compliance * d + noise)
