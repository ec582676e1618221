"""What a stored run needs, typed: :class:`RunSpec` and its parts.

A :class:`RunSpec` is stored with its session as JSON (:meth:`RunSpec.to_dict`), so a
resume rebuilds the same run from the log alone. :meth:`RunSpec.from_dict` also reads
the earlier flat layout (``robot`` a URL with ``robot_options``, ``probe_seed``). Every
default is the physical protocol's (:mod:`palpate.runs.protocol`). SI units throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Literal

from palpate.errors import ConfigError
from palpate.geometry import Shape, Workspace
from palpate.gpas.session import SessionConfig
from palpate.robot.safety import SafetyLimits
from palpate.robot.sim import Faults
from palpate.runs import protocol as physical
from palpate.runs.protocol import PhantomPose, physical_session_config
from palpate.tissue.phantoms import PHYSICAL_PHANTOMS, physical_phantom

__all__ = ["TissueSpec", "RobotSpec", "ProbeSpec", "RunSpec", "GPKind"]

GPKind = Literal["exact", "local", "auto"]


def _positive(owner: str, name: str, v: Any, *, zero: bool = False) -> None:
    ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and (v >= 0 if zero else v > 0)
    if not ok:
        raise ConfigError(f"{owner}.{name} must be a {'non-negative' if zero else 'positive'} finite number (SI units); got {v!r}")


def _plain(v: Any) -> Any:
    """A JSON-ready value (arrays and tuples as lists)."""
    if hasattr(v, "tolist"):
        return v.tolist()
    return list(v) if isinstance(v, tuple) else v


def _from_fields(cls: type, d: Any, what: str) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise ConfigError(f"{what} must be a mapping; got {d!r}")
    known = {f.name for f in fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise ConfigError(f"unknown {what} key(s): {', '.join(sorted(unknown))}")
    return dict(d)


@dataclass(frozen=True)
class TissueSpec:
    """The measurement source of a run.

    ``kind="sigmoid"``: a simulated :class:`~palpate.tissue.SigmoidTissue` around the
    physical phantom ``shape`` (``disk``, ``horseshoe``; or ``wkt`` with the polygon in
    ``wkt`` m), of ``area`` m^2 (None: the phantom's), at ``center`` (2,) m (None: the
    region's centre), with ``noise`` (fraction of the stiffness range), ``bias``
    (fraction per m) and ``slope`` (1/m). ``kind="recording"``: the stiffness map of the
    recording imported as session ``session`` in the same log, with ``noise`` added.
    ``kind="unknown"``: real tissue on a real robot whose tumor is not known (no error
    metrics); on a real robot a ``sigmoid`` tissue is the phantom's known tumor, the
    ground truth the error is measured against, and nothing is simulated.
    """

    kind: Literal["sigmoid", "recording", "unknown"] = "sigmoid"
    shape: str = "disk"
    area: float | None = None
    center: tuple[float, float] | None = None
    wkt: str | None = None
    name: str | None = None
    session: str | None = None
    noise: float = physical.NOISE
    bias: float = 0.0
    slope: float = 1400.0

    def __post_init__(self) -> None:
        if self.kind not in ("sigmoid", "recording", "unknown"):
            raise ConfigError(f"unknown tissue kind {self.kind!r}; expected 'sigmoid', 'recording' or 'unknown'")
        if self.kind == "unknown":
            pass
        elif self.kind == "sigmoid":
            if self.shape == "wkt":
                if not isinstance(self.wkt, str):
                    raise ConfigError("a 'wkt' tumor needs its polygon in TissueSpec.wkt")
            elif self.shape not in PHYSICAL_PHANTOMS:
                raise ConfigError(f"unknown tumor shape {self.shape!r}; expected {', '.join(PHYSICAL_PHANTOMS)} or wkt")
        elif not isinstance(self.session, str) or not self.session:
            raise ConfigError("a recording tissue needs the id of the imported recording (TissueSpec.session)")
        if self.area is not None:
            _positive("TissueSpec", "area", self.area)
        if self.center is not None:
            c = tuple(self.center)
            if len(c) != 2 or not all(isinstance(v, int | float) and math.isfinite(v) for v in c):
                raise ConfigError(f"TissueSpec.center must be 2 finite numbers (m); got {self.center!r}")
            object.__setattr__(self, "center", (float(c[0]), float(c[1])))
        _positive("TissueSpec", "noise", self.noise, zero=True)
        _positive("TissueSpec", "slope", self.slope)
        if not (isinstance(self.bias, int | float) and math.isfinite(self.bias)):
            raise ConfigError(f"TissueSpec.bias must be a finite number; got {self.bias!r}")

    def tumor(self, workspace: Workspace) -> Shape:
        """The true tumor of a simulated tissue, placed in ``workspace``."""
        if self.kind != "sigmoid":
            raise ConfigError("a recording tissue has no known tumor")
        if self.shape == "wkt":
            return Shape.from_wkt(str(self.wkt), name=self.name or "wkt")
        return physical_phantom(self.shape).shape(workspace, area=self.area, center=self.center)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        if d["center"] is not None:
            d["center"] = list(d["center"])
        return {k: v for k, v in d.items() if v is not None}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TissueSpec:
        d = _from_fields(cls, d, "tissue")
        if "center" in d and d["center"] is not None:
            d["center"] = tuple(d["center"])
        return cls(**d)


@dataclass(frozen=True)
class RobotSpec:
    """The robot: its ``url`` (``sim://PSM1``); for the simulated robot its RMS
    ``position_error`` m, ``seed`` and the ``faults`` to inject."""

    url: str = physical.ROBOT_URL
    position_error: float = physical.POSITION_ERROR
    seed: int = 0
    faults: Faults | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.url, str) or "://" not in self.url:
            raise ConfigError(f"RobotSpec.url must be a robot URL (sim://PSM1, dvrk://PSM1); got {self.url!r}")
        _positive("RobotSpec", "position_error", self.position_error, zero=True)
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool)):
            raise ConfigError(f"RobotSpec.seed must be an integer; got {self.seed!r}")
        if isinstance(self.faults, dict):
            try:
                object.__setattr__(self, "faults", Faults(**self.faults))
            except TypeError as exc:
                raise ConfigError(f"RobotSpec.faults: {exc}") from exc

    @property
    def simulated(self) -> bool:
        """Whether the URL names the simulated robot (``sim://``)."""
        return self.url.startswith("sim:")

    def options(self) -> dict[str, Any]:
        """The keyword options of :func:`palpate.robot.urls.open_robot` (none for a real arm)."""
        if not self.simulated:
            return {}
        out: dict[str, Any] = {"position_error": self.position_error, "seed": self.seed}
        if self.faults is not None:
            out["faults"] = self.faults
        return out

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"url": self.url, "position_error": self.position_error, "seed": self.seed}
        if self.faults is not None:
            d["faults"] = {f.name: _plain(getattr(self.faults, f.name)) for f in fields(self.faults)}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RobotSpec:
        return cls(**_from_fields(cls, d, "robot"))


@dataclass(frozen=True)
class ProbeSpec:
    """The probe: its ``url`` (``sim://``: the simulated probe reading the simulated
    tissue, with noise ``seed``; ``serial:///dev/ttyACM0`` or any pyserial URL: the PALP
    probe), the path of its ``calibration`` file (JSON,
    :meth:`palpate.probe.calibration.Calibration.save`; None: the nominal map), the
    simulated probe's moving average of ``filter_window`` samples at 300 Hz (1: none; the
    PALP's is 50), and ``lag``, the seconds each sample's position is moved back along the
    path before it is told or mapped (:func:`palpate.probe.lag.place_at_filter_centre`;
    0: uncorrected)."""

    seed: int = 0
    url: str = "sim://"
    calibration: str | None = None
    filter_window: int = 1
    lag: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool)):
            raise ConfigError(f"ProbeSpec.seed must be an integer; got {self.seed!r}")
        if not isinstance(self.url, str) or not self.url:
            raise ConfigError(f"ProbeSpec.url must be a probe URL (sim://, serial:///dev/ttyACM0); got {self.url!r}")
        if self.calibration is not None and (not isinstance(self.calibration, str) or not self.calibration):
            raise ConfigError(f"ProbeSpec.calibration must be a file path or None; got {self.calibration!r}")
        if self.simulated and self.calibration is not None:
            raise ConfigError("the simulated probe (sim://) takes no calibration file; it is for a PALP on a serial port")
        w = self.filter_window
        if not (isinstance(w, int) and not isinstance(w, bool) and w >= 1):
            raise ConfigError(f"ProbeSpec.filter_window must be an integer >= 1 samples; got {w!r}")
        _positive("ProbeSpec", "lag", self.lag, zero=True)

    @property
    def simulated(self) -> bool:
        """Whether the URL names the simulated probe (``sim://``)."""
        return self.url.startswith("sim:")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"seed": self.seed}
        if not self.simulated:
            d["url"] = self.url
        if self.calibration is not None:
            d["calibration"] = self.calibration
        if self.filter_window != 1:
            d["filter_window"] = self.filter_window
        if self.lag:
            d["lag"] = self.lag
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ProbeSpec:
        return cls(**_from_fields(cls, d, "probe"))


@dataclass(frozen=True)
class RunSpec:
    """A palpation run (defaults: the physical protocol).

    ``protocol``: ``"adaptive"`` (ask/tell session sliding between batch points) or
    ``"raster"``. ``width`` x ``height`` m, candidate grid ``nx`` x ``ny``. ``tissue``,
    ``robot``, ``probe``: :class:`TissueSpec`, :class:`RobotSpec`, :class:`ProbeSpec`;
    ``phantom`` where the simulated phantom lies in the robot frame. ``depth`` m of
    indentation, ``speed`` m/s, ``spacing`` m between samples, ``row_spacing`` m between
    raster rows; ``limits`` the :class:`~palpate.robot.SafetyLimits`. ``gp``: the GP
    fusing the samples (``exact``; ``local``, :class:`palpate.gp.LocalGP`; ``auto``,
    :func:`palpate.gp.make_model`'s choice by the expected number of samples).
    """

    protocol: Literal["adaptive", "raster"] = "adaptive"
    session: SessionConfig = field(default_factory=physical_session_config)
    width: float = physical.WIDTH
    height: float = physical.HEIGHT
    nx: int = physical.GRID
    ny: int = physical.GRID
    tissue: TissueSpec = field(default_factory=TissueSpec)
    robot: RobotSpec = field(default_factory=RobotSpec)
    probe: ProbeSpec = field(default_factory=ProbeSpec)
    phantom: PhantomPose = field(default_factory=PhantomPose)
    depth: float = physical.DEPTH
    speed: float = physical.SPEED
    spacing: float = physical.SPACING
    row_spacing: float = physical.ROW_SPACING
    limits: SafetyLimits = field(default_factory=SafetyLimits.thesis)
    gp: GPKind = "exact"

    def __post_init__(self) -> None:
        if self.protocol not in ("adaptive", "raster"):
            raise ConfigError(f"protocol must be 'adaptive' or 'raster'; got {self.protocol!r}")
        for name in ("width", "height", "depth", "speed", "spacing", "row_spacing"):
            _positive("RunSpec", name, getattr(self, name))
        for name in ("nx", "ny"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 2):
                raise ConfigError(f"RunSpec.{name} must be an integer >= 2; got {v!r}")
        for name, typ in (("session", SessionConfig), ("tissue", TissueSpec), ("robot", RobotSpec), ("probe", ProbeSpec),
                          ("phantom", PhantomPose), ("limits", SafetyLimits)):
            if not isinstance(getattr(self, name), typ):
                raise ConfigError(f"RunSpec.{name} must be a {typ.__name__}; got {type(getattr(self, name)).__name__}")
        if self.gp not in ("exact", "local", "auto"):
            raise ConfigError(f"RunSpec.gp must be 'exact', 'local' or 'auto'; got {self.gp!r}")
        n_grid = self.nx * self.ny
        for name in ("batch_size", "n_initial"):
            v = getattr(self.session, name)
            if v > n_grid:
                raise ConfigError(f"{name} {v} is larger than the {n_grid} grid candidates ({self.nx} x {self.ny})")
        lim = self.limits
        if self.depth > lim.max_indentation:
            raise ConfigError(f"depth {self.depth * 1e3:.2f} mm exceeds max_indentation {lim.max_indentation * 1e3:.2f} mm")
        if self.speed > lim.max_speed:
            raise ConfigError(f"speed {self.speed * 1e3:.2f} mm/s exceeds max_speed {lim.max_speed * 1e3:.2f} mm/s")
        if self.robot.simulated != self.probe.simulated:
            raise ConfigError(
                f"robot {self.robot.url!r} and probe {self.probe.url!r} do not go together: the simulated robot reads the "
                "simulated tissue (--probe sim://), a real arm the PALP probe on its port (--probe serial:///dev/ttyACM0)"
            )
        if self.robot.simulated and self.tissue.kind == "unknown":
            raise ConfigError("a simulated run needs a simulated tissue (a tumor or a recording), not 'unknown'")
        if not self.robot.simulated and self.tissue.kind == "recording":
            raise ConfigError("a recording's map is a simulated tissue; a real arm palpates real tissue (--tumor, or unknown)")

    def safety_limits(self) -> SafetyLimits:
        return self.limits

    def workspace(self) -> Workspace:
        """The commanded region and its candidate grid."""
        return Workspace(self.width, self.height, (0.0, 0.0), self.nx, self.ny)

    def to_dict(self) -> dict[str, Any]:
        return {
            "protocol": self.protocol,
            "session": self.session.to_dict(),
            "width": self.width,
            "height": self.height,
            "nx": self.nx,
            "ny": self.ny,
            "tissue": self.tissue.to_dict(),
            "robot": self.robot.to_dict(),
            "probe": self.probe.to_dict(),
            "phantom": self.phantom.to_dict(),
            "depth": self.depth,
            "speed": self.speed,
            "spacing": self.spacing,
            "row_spacing": self.row_spacing,
            "limits": self.limits.to_dict(),
            "gp": self.gp,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunSpec:
        """The spec of :meth:`to_dict`, or of the earlier flat layout (``robot`` a URL and
        ``robot_options``, ``probe_seed``)."""
        if not isinstance(d, dict):
            raise ConfigError(f"a run spec must be a mapping; got {type(d).__name__}")
        d = dict(d)
        legacy = {"robot_options", "probe_seed"}
        unknown = set(d) - {f.name for f in fields(cls)} - legacy
        if unknown:
            raise ConfigError(f"unknown run spec key(s): {', '.join(sorted(unknown))}")
        if isinstance(d.get("robot"), str) or "robot_options" in d:
            opts = d.pop("robot_options", None) or {}
            if not isinstance(opts, dict):
                raise ConfigError(f"robot_options must be a mapping; got {opts!r}")
            d["robot"] = {"url": d.get("robot", physical.ROBOT_URL), **opts}
        if "probe_seed" in d:
            d["probe"] = {"seed": d.pop("probe_seed")}
        if isinstance(d.get("session"), dict):
            d["session"] = SessionConfig.from_dict(d["session"])
        for name, typ in (("tissue", TissueSpec), ("robot", RobotSpec), ("probe", ProbeSpec), ("phantom", PhantomPose)):
            if name in d:
                d[name] = typ.from_dict(d[name])
        if "limits" in d:
            lim = d["limits"]
            if not isinstance(lim, dict):
                raise ConfigError(f"RunSpec.limits must be a mapping; got {lim!r}")
            try:
                d["limits"] = SafetyLimits(**lim)
            except TypeError as exc:
                raise ConfigError(f"RunSpec.limits: {exc}") from exc
        return cls(**d)
