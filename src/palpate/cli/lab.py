"""The options of ``session run`` that choose the hardware, and the check before motion.

``--robot dvrk://PSM1 --probe serial:///dev/ttyACM0 [--calibration FILE]`` runs on a lab's
arm and PALP probe (``sim://`` for either is the simulation, the default); the tissue's
corner ``--origin-mm X,Y,Z`` in the robot frame with ``--tilt-deg`` / ``--yaw-deg`` says
where the region lies; ``--max-force-n`` lowers ``F_max``. Before anything moves the
command prints what it will do (:func:`palpate.runs.hardware.motion_plan`) and, on a
real arm, asks for confirmation unless ``--yes``; without a terminal and without
``--yes`` it refuses. Lengths are millimetres and forces newtons on the command line.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import click

from palpate.cli.options import Quantity

__all__ = ["lab_options", "pop_lab_options", "lab_fields", "confirm_motion", "LAB_OPTION_NAMES"]

LAB_OPTION_NAMES = ("probe", "calibration", "max_force_n", "yes", "origin_mm", "tilt_deg", "yaw_deg")


class Point3(click.ParamType):
    """Three finite numbers ``X,Y,Z`` (mm)."""

    name = "X,Y,Z"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> tuple[float, float, float]:
        if isinstance(value, tuple):
            return value
        parts = [p.strip() for p in str(value).split(",")]
        try:
            xyz = tuple(float(p) for p in parts)
        except ValueError:
            self.fail(f"expected three numbers X,Y,Z in mm; got {value!r}", param, ctx)
        if len(xyz) != 3 or not all(abs(v) < 1e4 for v in xyz):
            self.fail(f"expected three finite numbers X,Y,Z in mm; got {value!r}", param, ctx)
        return (xyz[0], xyz[1], xyz[2])


def lab_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """The hardware options of ``session run``."""
    angle = Quantity("deg", min=-89.0, max=89.0, metavar="DEG")
    opts = [
        click.option("--probe", "probe", default="sim://", show_default=True,
                     help="Probe URL: sim:// (the simulated tissue), or the PALP probe's port: serial:///dev/ttyACM0, a "
                          "device path, any pyserial URL."),
        click.option("--calibration", "calibration", type=click.Path(dir_okay=False, exists=True, readable=True),
                     default=None, help="The PALP probe's calibration file (JSON; default: the nominal map)."),
        click.option("--max-force-n", "max_force_n", type=Quantity("N", min=0, min_open=True, metavar="N"), default=None,
                     help="Lower F_max, the largest contact force (default: the probe's spring rate at its largest "
                          "usable deflection, 0.88 N); more is a probe-side fault (hold, retract)."),
        click.option("--origin-mm", "origin_mm", type=Point3(), default=None,
                     help="The region's first corner in the robot frame, mm (needed on a real arm; docs/robot.md)."),
        click.option("--tilt-deg", "tilt_deg", type=angle, default=None,
                     help="The tissue surface's tilt about the robot's x axis, degrees (default: 3 simulated, 0 real)."),
        click.option("--yaw-deg", "yaw_deg", type=angle, default=None,
                     help="The region's turn about the vertical, degrees (default: 5 simulated, 0 real)."),
        click.option("--yes", "yes", is_flag=True, help="Do not ask before moving a real arm."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def pop_lab_options(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Take the hardware options out of a command's keyword arguments."""
    return {k: kwargs.pop(k) for k in LAB_OPTION_NAMES if k in kwargs}


def lab_fields(robot: str, lab: dict[str, Any], *, seed: int, position_error: float) -> dict[str, Any]:
    """The :class:`~palpate.runs.spec.RunSpec` fields of the hardware options (SI units),
    checked here so a bad choice fails before any session is stored."""
    from palpate.runs.hardware import default_max_force, load_calibration
    from palpate.runs.protocol import PHANTOM_POSE, PhantomPose

    simulated = robot.startswith("sim:")
    probe = lab.get("probe") or "sim://"
    if simulated != probe.startswith("sim:"):
        if simulated:
            raise click.BadParameter(f"the simulated robot reads the simulated tissue; got probe {probe!r} (use sim://, "
                                     "or a real arm with --robot dvrk://PSM1)", param_hint="'--probe'")
        raise click.BadParameter(f"a real arm ({robot}) needs the PALP probe on its port, e.g. --probe "
                                 "serial:///dev/ttyACM0; got sim://", param_hint="'--probe'")
    if lab.get("calibration") and simulated:
        raise click.BadParameter("the simulated probe takes no calibration file", param_hint="'--calibration'")
    if lab.get("calibration"):
        load_calibration(lab["calibration"])
    f_max = default_max_force()
    if lab.get("max_force_n") is not None:
        if lab["max_force_n"] > f_max:
            raise click.BadParameter(f"can only lower F_max ({f_max:.3f} N: the probe's spring rate at its largest "
                                     f"usable deflection); got {lab['max_force_n']:g} N", param_hint="'--max-force-n'")
        f_max = float(lab["max_force_n"])
    origin = lab.get("origin_mm")
    if origin is None and not simulated:
        raise click.BadParameter(f"a real arm needs the region's first corner in its frame (mm), e.g. --origin-mm "
                                 f"-27,-24.5,-100; see docs/robot.md (robot {robot})", param_hint="'--origin-mm'")
    tilt, yaw = lab.get("tilt_deg"), lab.get("yaw_deg")
    pose = PhantomPose(
        origin=PHANTOM_POSE.origin if origin is None else tuple(v * 1e-3 for v in origin),
        tilt_deg=(PHANTOM_POSE.tilt_deg if simulated else 0.0) if tilt is None else tilt,
        yaw_deg=(PHANTOM_POSE.yaw_deg if simulated else 0.0) if yaw is None else yaw,
    )
    robot_spec: dict[str, Any] = {"url": robot, "position_error": position_error, "seed": seed}
    probe_spec: dict[str, Any] = {"seed": seed}
    if not simulated:
        probe_spec["url"] = probe
        if lab.get("calibration"):
            from pathlib import Path

            probe_spec["calibration"] = str(Path(lab["calibration"]).resolve())
    return {"robot": robot_spec, "probe": probe_spec, "phantom": pose, "max_force": f_max}


def require_confirmable(spec: Any, *, yes: bool) -> None:
    """Refuse at once (``UsageFailure``) a real arm that :func:`confirm_motion` could not
    ask about: no ``--yes`` and no terminal."""
    from palpate.cli.main import UsageFailure

    if not spec.robot.simulated and not yes and not sys.stdin.isatty():
        raise UsageFailure(f"{spec.robot.url} is a real arm and there is no terminal to confirm on; pass --yes to run "
                           "without asking")


def confirm_motion(spec: Any, *, yes: bool) -> None:
    """On a real arm, print what ``spec`` will do (stderr) and ask before it moves unless
    ``yes``; without a terminal to ask on, refuse (``UsageFailure``, one line)."""
    from palpate.cli.main import UsageFailure
    from palpate.runs.hardware import motion_plan

    if spec.robot.simulated:  # the simulated arm moves nothing real: no plan, no question
        return
    for line in motion_plan(spec):
        click.echo(line, err=True)
    if yes:
        return
    require_confirmable(spec, yes=yes)
    if not click.confirm(f"Move {spec.robot.url} as above?", default=False, err=True):
        raise UsageFailure("not confirmed; nothing moved")
