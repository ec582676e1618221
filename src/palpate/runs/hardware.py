"""The robot and probe of a stored run, simulated or real, and what a run will do.

:func:`open_real` opens the real arm (``dvrk://PSM1``) and the PALP probe on its
serial port that a :class:`~palpate.runs.spec.RunSpec` names, the probe read through
:class:`~palpate.probe.sensor.PalpSensor` (its calibration file, ``F_max`` checked on
every streamed sample); :func:`palpate.runs.runner.open_rig` opens either kind. :func:`motion_plan` is the text ``session run`` prints before
any motion: the region's corners in the robot frame, the speeds, the limits, ``F_max``.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path

from palpate.errors import ConfigError
from palpate.probe.calibration import Calibration
from palpate.probe.sensor import PalpSensor
from palpate.robot.interface import Robot
from palpate.robot.safety import max_contact_force
from palpate.runs.protocol import region_corners
from palpate.runs.spec import RunSpec

__all__ = ["open_real", "load_calibration", "default_max_force", "motion_plan", "REGISTRATION_SPEED", "REGISTRATION_CLEARANCE"]

#: The plane registration's descent speed, m/s, and its start height above each corner, m
#: (:func:`palpate.robot.routines.register_tissue_plane`'s defaults).
REGISTRATION_SPEED = 2e-3
REGISTRATION_CLEARANCE = 5e-3
#: How far below a corner the registration's descent may go before it gives up, m.
REGISTRATION_MAX_DESCENT = 12e-3


def load_calibration(path: str | Path) -> Calibration:
    """A probe calibration file (JSON, :meth:`Calibration.save`); ConfigError naming the
    file when it cannot be read or is not one."""
    try:
        return Calibration.load(path)
    except OSError as exc:
        raise ConfigError(f"calibration file {str(path)!r}: {exc.strerror or exc}") from exc
    except (ValueError, KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"calibration file {str(path)!r} is not a probe calibration: {exc}") from exc


def default_max_force() -> float:
    """``F_max`` newtons of the PALP probe: its spring rate (80 N/m) at its largest usable
    deflection (the 12 mm hard stop less the 1 mm margin)."""
    return max_contact_force()


def open_real(spec: RunSpec) -> tuple[Robot, PalpSensor]:
    """The real arm (not entered, not enabled) and the PALP probe (opened, its calibration
    file loaded, ``F_max`` on every streamed sample) of a ``spec`` that names them."""
    from palpate.robot.urls import open_robot

    if spec.robot.simulated:
        raise ConfigError(f"open_real opens a real arm; {spec.robot.url!r} is the simulated one")
    calibration = None if spec.probe.calibration is None else load_calibration(spec.probe.calibration)
    robot = open_robot(spec.robot.url, **spec.robot.options())
    try:
        sensor = PalpSensor.open_url(
            spec.probe.url,
            probe_options={"calibration": calibration},
            clock=robot.now,
            max_force_n=spec.limits.max_force,
        )
    except BaseException:
        with contextlib.suppress(Exception):
            robot.close()
        raise
    return robot, sensor


def _mm(v: float) -> str:
    return f"{v * 1e3:.1f}"


def motion_plan(spec: RunSpec) -> Iterator[str]:
    """Lines saying what ``spec`` will do before it moves: the robot and probe, the
    region's corners in the robot frame (mm), the registration, the palpation's depth and
    speeds, the safety limits and ``F_max``."""
    pose = spec.phantom.plane()
    corners = pose.to_robot(region_corners(spec.width, spec.height), 0.0)
    lim = spec.limits
    probe = spec.probe.url + ("" if spec.probe.simulated else f" (calibration: {spec.probe.calibration or 'nominal, uncalibrated'})")
    yield f"robot {spec.robot.url}, probe {probe}"
    yield (f"region {_mm(spec.width)} x {_mm(spec.height)} mm, tilted {spec.phantom.tilt_deg:g} deg, "
           f"turned {spec.phantom.yaw_deg:g} deg; its corners in the robot frame (mm):")
    for i, c in enumerate(corners):
        yield f"  corner {i}: x {c[0] * 1e3:8.2f}  y {c[1] * 1e3:8.2f}  z {c[2] * 1e3:8.2f}"
    n = pose.normal
    yield (f"registration: at each corner from {_mm(REGISTRATION_CLEARANCE)} mm above, down along "
           f"({-n[0]:.3f}, {-n[1]:.3f}, {-n[2]:.3f}) at {_mm(REGISTRATION_SPEED)} mm/s until contact, at most "
           f"{_mm(REGISTRATION_CLEARANCE + REGISTRATION_MAX_DESCENT)} mm down")
    sc = spec.session
    if spec.protocol == "adaptive":
        what = f"adaptive: {sc.n_initial} initial points, then {sc.iterations} batches of {sc.batch_size} ({sc.algorithm})"
    else:
        what = f"raster: rows {_mm(spec.row_spacing)} mm apart"
    yield f"palpation {what}; sliding {_mm(spec.depth)} mm deep at {_mm(spec.speed)} mm/s, a sample every {_mm(spec.spacing)} mm"
    yield (f"limits: indentation <= {_mm(lim.max_indentation)} mm, speed <= {_mm(lim.max_speed)} mm/s, transits "
           f"{_mm(lim.safe_height)} mm above the surface, pose at most {lim.state_timeout:g} s old, tracking within "
           f"{_mm(lim.tracking_tolerance)} mm")
    f_max = "not checked" if lim.max_force is None else f"{lim.max_force:.3f} N"
    yield f"F_max (largest contact force, a probe-side fault: hold, retract): {f_max}"
