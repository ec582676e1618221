"""Palpation routines on a robot: tissue-plane registration and the raster scan.

These are the thesis's dVRK procedures (sections 2.3 and 3.5):

* :func:`register_tissue_plane`: touch the four corners of the region with the probe (contact =
  deflection above 4 sigma), fit the tissue plane to the contacts
  (:func:`palpate.tissue.plane.fit_plane`).
* :func:`raster_scan`: a continuous boustrophedon raster in contact (rows 2 mm apart,
  5 mm/s, one sample per mm by default).

The adaptive session on a robot is :func:`palpate.runs.palpation.adaptive_palpation`.

Every sample goes to ``sink`` (the session store commits it) before it counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError, RobotError
from palpate.geometry import Workspace
from palpate.paths import raster_path
from palpate.probe.sensor import CONTACT_THRESHOLD, Sensor
from palpate.robot.interface import Robot
from palpate.robot.safety import PalpationController, Sample, SampleSink
from palpate.tissue.plane import TissuePlane, fit_plane

__all__ = [
    "Registration",
    "register_tissue_plane",
    "raster_scan",
    "raster_points",
]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Registration:
    """A registered tissue plane: ``plane``, the four ``contacts`` (4, 3) metres, the RMS
    distance of the contacts from the plane (m), and the region's ``width`` x ``height``
    metres (from the commanded corners projected on the plane)."""

    plane: TissuePlane
    contacts: F64
    residual: float
    width: float
    height: float

    def workspace(self, *, nx: int = 200, ny: int = 200) -> Workspace:
        return Workspace(self.width, self.height, (0.0, 0.0), nx, ny)


def register_tissue_plane(
    robot: Robot,
    sensor: Sensor,
    corners: ArrayLike,
    *,
    approach: ArrayLike = (0.0, 0.0, 1.0),
    clearance: float = 5e-3,
    step: float = 50e-6,
    speed: float = 2e-3,
    max_descent: float = 12e-3,
    contact_threshold: float = CONTACT_THRESHOLD,
    state_timeout: float = 0.1,
    controller: PalpationController | None = None,
) -> Registration:
    """Register the tissue plane from four corner contacts.

    ``corners`` (4, 3) metres: the region's corners in order (origin, +u end, opposite,
    +v end), on or near the surface; ``approach`` (3,) the outward normal guess. At each
    corner the probe moves to ``clearance`` above it, descends in ``step`` increments at
    ``speed`` until the deflection exceeds ``contact_threshold`` (or fails after
    ``max_descent``), records the measured pose and lifts off. The plane is the SVD fit of
    the contacts; its in-plane frame is the commanded corners projected on it (origin at
    corner 0, ``u`` toward corner 1), so the region is the one the operator chose.

    With ``controller`` (a :class:`PalpationController` on ``robot`` and ``sensor`` over
    the expected plane) every move and every descent step goes through it: its checks
    (operator stop, arm state, stale pose, the probe's stream, ``F_max``) and its safe
    stop on any fault; a corner without contact is a probe-side fault (hold, retract).
    Without it, the moves go to ``robot`` directly (a robot already known to be safe,
    e.g. simulated).
    """
    C = np.asarray(corners, dtype=np.float64)
    if C.shape != (4, 3) or not np.all(np.isfinite(C)):
        raise ConfigError(f"corners must be a finite (4, 3) array in metres; got shape {C.shape}")
    n0 = np.asarray(approach, dtype=np.float64).reshape(3)
    n0 = n0 / np.linalg.norm(n0)
    for name, v in (("clearance", clearance), ("step", step), ("speed", speed), ("max_descent", max_descent)):
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"register_tissue_plane: {name} must be > 0 (SI units); got {v!r}")
    contacts = []
    for i, c in enumerate(C):
        above = c + clearance * n0
        key = 2**40 + i * 1_000_000
        if controller is not None:
            controller.move_to(above, check=False)
            sp = robot.setpoint_cp().position
            pose = controller.descend_to_contact(sp, -n0, step=step, speed=speed, max_distance=clearance + max_descent,
                                                 threshold=contact_threshold, key=key)
            found = None if pose is None else pose.position
        else:
            if not robot.move_cp(above).wait(2.0 * clearance / speed + 30.0):
                raise RobotError(f"registration: move above corner {i} did not complete")
            sp = robot.setpoint_cp().position
            found = None
            n_steps = int(math.ceil((clearance + max_descent) / step))
            for k in range(1, n_steps + 1):
                robot.sleep(step / speed)
                robot.servo_cp(sp - k * step * n0)
                r = sensor.read(key=key + k)
                if r.deflection > contact_threshold:
                    found = robot.measured_cp(max_age=state_timeout).position
                    break
        if found is None:
            why = f"registration: no contact at corner {i} within {(clearance + max_descent) * 1e3:.1f} mm of descent"
            if controller is not None:
                controller.fault(f"contact: {why}", kind="probe", retract=True)
            raise RobotError(why)
        contacts.append(found)
        if controller is not None:
            controller.move_to(found + clearance * n0, check=False)
        elif not robot.move_cp(found + clearance * n0).wait(2.0 * clearance / speed + 30.0):
            raise RobotError(f"registration: lift-off at corner {i} did not complete")
    P = np.asarray(contacts)
    fit = fit_plane(P)
    centroid = np.asarray(fit.centroid_m)
    n = np.asarray(fit.axes[2]) if np.dot(fit.axes[2], n0) > 0 else -np.asarray(fit.axes[2])
    resid = fit.residual_rms_m
    proj = C - ((C - centroid) @ n)[:, None] * n
    plane = TissuePlane(proj[0], proj[1] - proj[0], n)
    uv, _ = plane.to_tissue(proj)
    width = float(np.linalg.norm(proj[1] - proj[0]))
    height = float(abs(uv[3, 1]))
    return Registration(plane, P, resid, width, height)


def raster_points(
    controller: PalpationController, *, row_spacing: float = 2e-3, spacing: float = 1e-3, centred: bool = True
) -> tuple[F64, NDArray[np.intp]]:
    """Commanded sample points (m, 2) of a raster over the controller's workspace and the
    row (0, 1, ...) each belongs to. Rows run along u, ``row_spacing`` apart, centred in
    the region when ``centred``."""
    ws = controller.workspace
    margin = 0.0
    if centred:
        margin = max(0.0, 0.5 * (ws.height - math.floor(ws.height / row_spacing + 1e-6) * row_spacing))
    way = raster_path(ws, row_spacing=row_spacing, margin=margin)
    if margin > 0:  # keep the rows' full length along u
        x0, _, x1, _ = ws.bounds
        way[:, 0] = np.where(way[:, 0] < (x0 + x1) / 2, x0, x1)
    pts, tags = controller.slide_points(way, spacing=spacing)
    rows = np.zeros(len(pts), dtype=np.intp)
    wp = np.flatnonzero(tags >= 0)
    # waypoints 2r and 2r+1 bound row r; the samples up to waypoint 2r+1 belong to row r
    row_of_wp = tags[wp] // 2
    j = 0
    for k in range(len(pts)):
        while j < len(wp) and wp[j] < k:
            j += 1
        rows[k] = row_of_wp[min(j, len(wp) - 1)]
    return pts, rows


def raster_scan(
    controller: PalpationController,
    *,
    depth: float,
    row_spacing: float = 2e-3,
    speed: float = 5e-3,
    spacing: float = 1e-3,
    sink: SampleSink | None = None,
    resume_at: int = 0,
) -> list[Sample]:
    """Continuous raster in contact (thesis baseline); samples from ``resume_at`` on.

    ``depth`` metres of indentation, ``speed`` m/s, ``spacing`` metres between samples.
    Returns the samples taken by this call (seq = index in the raster).
    """
    pts, rows = raster_points(controller, row_spacing=row_spacing, spacing=spacing)
    if resume_at >= len(pts):
        return []
    controller.transit(pts[resume_at], depth)
    samples = controller.slide(pts[resume_at:], depth=depth, speed=speed, first_seq=resume_at, sink=_with_meta(sink, rows, resume_at))
    return samples


def _with_meta(sink: SampleSink | None, rows: NDArray[np.intp], offset: int) -> SampleSink | None:
    if sink is None:
        return None

    def wrapped(s: Sample) -> None:
        s.meta["batch"] = int(rows[s.seq])
        s.meta["iteration"] = 0
        sink(s)

    return wrapped
