"""One simulated palpation trial: a session measuring a simulated tissue.

:func:`run_session` is the one loop that drives a session against a simulated tissue
(ask, measure, tell); :func:`simulate` sets up a trial's tissue, session and noise stream
from a :class:`TrialSpec` and runs it; :func:`run_trial` adds the final metrics.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from palpate.errors import ConfigError, NoContrastError
from palpate.geometry import Shape, Workspace, thesis_workspace
from palpate.gpas.boundary import BoundaryMetrics
from palpate.gpas.config import SessionConfig, gp_noise_for
from palpate.gpas.levels import LevelFallbackWarning
from palpate.gpas.methods import method_config
from palpate.gpas.session import Plan, Session
from palpate.tissue.model import SigmoidTissue, Tissue
from palpate.tissue.phantoms import THESIS_TUMORS, phantom

__all__ = ["TrialSpec", "TrialResult", "Simulation", "run_trial", "run_session", "simulate", "thesis_tumor", "TUMORS"]

TUMORS = THESIS_TUMORS

#: Short names a trial table (a sweep file) may use for the session config's keys.
SHORT_KEYS: Mapping[str, str] = {
    "algorithm": "algorithm",
    "gamma": "gamma",
    "iterations": "iterations",
    "batch_size": "batch_size",
    "n_initial": "n_initial",
    "alpha": "level.alpha",
    "lengthscale": "model.lengthscale",
    "kernel": "model.kernel",
}


#: Length units a shape file's name may state after ``#`` (``"lesion.wkt#cm"``), in metres.
SHAPE_FILE_UNITS: Mapping[str, float] = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
_SHAPE_SUFFIXES = (".wkt", ".json", ".geojson", ".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def thesis_tumor(name: str, workspace: Workspace | None = None) -> Shape:
    """The tumor ``name`` in ``workspace`` (the thesis's by default): a registered phantom
    (:mod:`palpate.tissue.phantoms`), or a shape file: WKT (``.wkt``) or GeoJSON
    (``.json``, ``.geojson``) in mm unless the name ends in ``#cm`` or ``#m``, or a top-view
    mask image spanning the workspace (``.png`` and other image types)."""
    from pathlib import Path

    from palpate.errors import GeometryError
    from palpate.tissue.phantoms import PHANTOMS

    ws = workspace or thesis_workspace()
    if name in PHANTOMS:
        return phantom(name, ws)
    path, _, unit = name.rpartition("#") if "#" in name else (name, "", "mm")
    p = Path(path)
    if p.suffix.lower() not in _SHAPE_SUFFIXES or unit not in SHAPE_FILE_UNITS:
        return phantom(name, ws)  # the registry's one-line error
    if not p.is_file():
        raise ConfigError(f"tumor file {path!r} does not exist (a tumor is one of {', '.join(PHANTOMS)} or a file)")
    suffix = p.suffix.lower()
    if suffix in (".wkt", ".json", ".geojson"):
        try:
            text = p.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"could not read tumor file {path!r}: {exc}") from exc
        scale = SHAPE_FILE_UNITS[unit]
        try:
            shape = (Shape.from_wkt(text, name=p.stem, scale=scale) if suffix == ".wkt"
                     else Shape.from_geojson(text, name=p.stem, scale=scale))
        except (ValueError, AttributeError) as exc:
            raise GeometryError(f"could not read tumor file {path!r}: {exc}") from exc
    else:
        shape = Shape.from_mask_image(p, ws, name=p.stem)
    if not shape.within(ws):
        x0, y0, x1, y1 = shape.geometry.bounds
        raise GeometryError(f"tumor file {path!r} spans x {x0 * 1e3:.1f}..{x1 * 1e3:.1f} mm, y {y0 * 1e3:.1f}.."
                            f"{y1 * 1e3:.1f} mm: outside the {ws.width * 1e3:g} x {ws.height * 1e3:g} mm workspace")
    return shape


def run_session(
    session: Session,
    tissue: Tissue,
    rng: np.random.Generator,
    *,
    truth: Shape | None = None,
    on_iteration: Callable[[Session, BoundaryMetrics | None], None] | None = None,
    on_plan: Callable[[Plan], None] | None = None,
    record: bool = False,
) -> list[float]:
    """Run ``session`` to completion measuring ``tissue``; return per-iteration errors.

    After each told batch, when ``record`` (or ``on_iteration``) and ``truth`` are given,
    the boundary error (% of the search area) is computed; the list holds one entry per
    told batch (initial design included), NaN where the boundary is undefined.
    ``on_plan(plan)`` sees each plan before it is measured.
    """
    errors: list[float] = []
    while not session.done:
        plan = session.ask()
        if on_plan is not None:
            on_plan(plan)
        values = tissue.measure(plan.points, rng)
        session.tell(plan.points, values)
        m: BoundaryMetrics | None = None
        if truth is not None and (record or on_iteration is not None):
            try:
                m = session.metrics(truth)
                errors.append(m.error_percent)
            except NoContrastError:
                errors.append(float("nan"))
        if on_iteration is not None:
            on_iteration(session, m)
    return errors


def _set_key(config: Any, path: list[str], value: Any, key: str) -> Any:
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise ConfigError(f"trial key {key!r}: {'.'.join(path)} is not a configuration section")
    names = {f.name for f in dataclasses.fields(config)}
    if path[0] not in names:
        raise ConfigError(f"trial key {key!r}: unknown key {path[0]!r}; expected one of {', '.join(sorted(names))}")
    current = getattr(config, path[0])
    new = _set_key(current, path[1:], value, key) if len(path) > 1 else value
    try:
        return replace(config, **{path[0]: new})
    except TypeError as exc:
        raise ConfigError(f"trial key {key!r}: {exc}") from exc


@dataclass(frozen=True)
class TrialSpec:
    """One simulated trial of the thesis's section-3.4 protocol (JSON-friendly).

    ``tumor`` a registered phantom name; ``noise`` and ``bias`` fractions of the range
    (eq. 3.4); ``slope`` the tissue's sigmoid slope, 1/m; ``seed`` fixes the initial design
    and the measurement noise, so trials with the same seed and different methods use
    common random numbers; ``config`` the session (its ``seed`` and ``model.noise_std``
    are the trial's: ``seed`` and :func:`palpate.gpas.config.gp_noise_for` of ``noise``);
    ``record`` keeps the per-iteration errors; ``method`` names the method for tables.
    """

    tumor: str = "horseshoe"
    noise: float = 0.01
    bias: float = 0.0
    seed: int = 0
    config: SessionConfig = field(default_factory=SessionConfig)
    slope: float = 1400.0
    record: bool = False
    method: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.config, SessionConfig):
            raise ConfigError(f"TrialSpec.config must be a SessionConfig; got {type(self.config).__name__}")
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool)):
            raise ConfigError(f"TrialSpec.seed must be an integer; got {self.seed!r}")
        from palpate.limits import MAX_RANGE_FRACTION

        for name in ("noise", "bias"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= MAX_RANGE_FRACTION):
                raise ConfigError(f"TrialSpec.{name} must be a finite fraction of the stiffness range within "
                                  f"+-{MAX_RANGE_FRACTION:g}; got {v!r}")
        if self.noise < 0:
            raise ConfigError(f"TrialSpec.noise must be >= 0; got {self.noise!r}")
        noise_std = gp_noise_for(self.noise)
        if self.config.seed != self.seed or self.config.model.noise_std != noise_std:
            cfg = replace(self.config, seed=self.seed, model=replace(self.config.model, noise_std=noise_std))
            object.__setattr__(self, "config", cfg)

    @classmethod
    def for_method(cls, method: str, *, base: SessionConfig | None = None, **fields: Any) -> TrialSpec:
        """The trial of method ``method`` (:func:`palpate.gpas.methods.method_config` on
        ``base``), labelled with its name; ``fields`` are the other TrialSpec fields."""
        return cls(config=method_config(method, base), method=method, **fields)

    def session_config(self) -> SessionConfig:
        """The session's configuration."""
        return self.config

    def with_(self, **changes: Any) -> TrialSpec:
        """A copy with ``changes`` (TrialSpec fields)."""
        return replace(self, **changes)

    def settings(self) -> dict[str, Any]:
        """The trial's settings as flat keys, in a fixed order: the trial's own fields (no
        ``seed``, ``record`` or ``config``), then the config's top-level keys by name and
        its sections' keys dotted (``model.lengthscale``); the config's seed and noise are
        the trial's and left out. For tables of what varies across trials."""
        out: dict[str, Any] = {"tumor": self.tumor, "noise": self.noise, "bias": self.bias, "slope": self.slope,
                               "method": self.method}
        for f in dataclasses.fields(self.config):
            v = getattr(self.config, f.name)
            if f.name == "seed":
                continue
            if dataclasses.is_dataclass(v):
                for g in dataclasses.fields(v):
                    if (f.name, g.name) != ("model", "noise_std"):
                        out[f"{f.name}.{g.name}"] = getattr(v, g.name)
            else:
                out[f.name] = v
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly dict (the config nested); :meth:`from_dict` reads it back."""
        return {"tumor": self.tumor, "noise": self.noise, "bias": self.bias, "seed": self.seed,
                "config": self.config.to_dict(), "slope": self.slope, "record": self.record, "method": self.method}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrialSpec:
        """The TrialSpec of a dict made by :meth:`to_dict`, or written by hand (a sweep file).

        Besides the fields, a hand-written table may give session config keys directly:
        dotted (``"model.lengthscale"``, ``"level.alpha"``) or by the short names of
        :data:`SHORT_KEYS` (``algorithm``, ``iterations``, ``lengthscale``, ...). Without
        ``config``, a ``method`` starts from that method's preset. Unknown keys raise
        ``ConfigError`` naming them.
        """
        if not isinstance(d, Mapping):
            raise ConfigError(f"a trial is a table/object; got {type(d).__name__}")
        own = {f.name for f in dataclasses.fields(cls)}
        plain = {k: v for k, v in d.items() if k in own}
        keys = {k: v for k, v in d.items() if k not in own}
        unknown = [k for k in keys if k not in SHORT_KEYS and "." not in k]
        if unknown:
            raise ConfigError(f"unknown trial field(s) {', '.join(sorted(unknown))}; expected a subset of "
                              f"{', '.join(sorted(own | set(SHORT_KEYS)))} or a dotted session config key")
        if "config" in plain:
            config = SessionConfig.from_dict(plain["config"])
        elif plain.get("method"):
            config = method_config(str(plain["method"]))
        else:
            config = SessionConfig()
        for k, v in keys.items():
            config = _set_key(config, SHORT_KEYS.get(k, k).split("."), v, k)
        plain["config"] = config
        try:
            return cls(**plain)
        except TypeError as exc:
            raise ConfigError(f"bad trial fields {dict(d)!r}: {exc}") from exc


@dataclass(frozen=True)
class TrialResult:
    """Outcome of one trial: final metrics, per-iteration errors, effort and time.

    ``level_fallbacks`` counts the :class:`palpate.gpas.levels.LevelFallbackWarning`\\ s
    the trial raised (early ones, with too few samples on one side, are expected).
    """

    spec: TrialSpec
    metrics: dict[str, float]
    errors: list[float]
    n_measurements: int
    path_length_m: float
    seconds: float
    level_fallbacks: int = 0

    @property
    def error_percent(self) -> float:
        return self.metrics["error_percent"]


@dataclass
class Simulation:
    """A simulated trial that has run: its session, per-iteration errors, tumor and workspace."""

    session: Session
    errors: list[float]
    truth: Shape
    workspace: Workspace
    level_fallbacks: int = 0


def simulate(
    spec: TrialSpec,
    *,
    workspace: Workspace | None = None,
    tumor: Shape | None = None,
    on_iteration: Callable[[Session, BoundaryMetrics | None], None] | None = None,
    on_plan: Callable[[Plan], None] | None = None,
) -> Simulation:
    """Run ``spec``'s session on its simulated tissue (thesis section 3.4).

    The tissue is ``spec``'s tumor (or ``tumor``) in ``workspace`` (the thesis's by
    default); the noise stream is seeded by ``SeedSequence([seed, 2])``. Level-fallback
    warnings are counted, not shown; other warnings pass through.
    """
    ws = workspace or thesis_workspace()
    shape = tumor or thesis_tumor(spec.tumor, ws)
    tissue = SigmoidTissue(shape, ws, noise=spec.noise, bias=spec.bias, slope=spec.slope)
    session = Session(ws, spec.config)
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 2]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LevelFallbackWarning)
        errors = run_session(session, tissue, rng, truth=shape, record=spec.record, on_iteration=on_iteration,
                             on_plan=on_plan)
        try:
            session.level_estimate()  # the final level, so that its fallback is counted too
        except NoContrastError:
            pass
    n_fallbacks = 0
    for w in caught:
        if issubclass(w.category, LevelFallbackWarning):
            n_fallbacks += 1
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
    return Simulation(session, errors, shape, ws, n_fallbacks)


def run_trial(spec: TrialSpec, *, workspace: Workspace | None = None, tumor: Shape | None = None) -> TrialResult:
    """Run one trial of the simulation protocol (thesis section 3.4)."""
    t0 = time.perf_counter()
    sim = simulate(spec, workspace=workspace, tumor=tumor)
    try:
        metrics = sim.session.metrics(sim.truth).to_dict()
    except NoContrastError:
        metrics = {"error_percent": 100.0 * sim.truth.area / sim.workspace.area}
    return TrialResult(spec, metrics, sim.errors, sim.session.n_measurements, sim.session.path_length,
                       time.perf_counter() - t0, sim.level_fallbacks)
