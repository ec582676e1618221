"""The configuration of an adaptive palpation session, and the rules every command shares.

* :class:`SessionConfig`: the tree (top-level protocol fields, and the sections
  :class:`ModelConfig`, :class:`LevelConfig`, :class:`StopConfig`), each section validated
  in its own ``__post_init__``; ``to_dict``/``from_dict`` round-trip it as nested JSON.

* :func:`gp_noise_for`: the one noise rule, from a simulated (or characterised) noise
  level to the GP's noise std, both fractions of the observed range.
* :func:`apply_overrides`: ``["model.lengthscale=3.5e-3", "seed=4"]`` applied to a frozen
  configuration tree (the command line's ``--set key=value``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from palpate.errors import ConfigError
from palpate.gp.kernels import KERNELS
from palpate.gp.model import GPHyperparameters, MeanBasis
from palpate.gpas.acquisition import Acquisition, Schedule, parse_acquisition

if TYPE_CHECKING:
    from palpate.gpas.travel import TravelCost

__all__ = [
    "GP_NOISE_FLOOR",
    "gp_noise_for",
    "apply_overrides",
    "parse_override",
    "ModelConfig",
    "LevelConfig",
    "StopConfig",
    "CoverageConfig",
    "PathConfig",
    "SessionConfig",
]

#: Floor on the GP's noise std (fraction of the observed range).
GP_NOISE_FLOOR = 0.01

T = TypeVar("T")


def gp_noise_for(noise: float) -> float:
    """The GP noise std for a measurement noise level ``noise`` (both fractions of the range).

    The probe's noise is a characterised quantity, so the protocols give the GP the
    measurement noise level itself, floored at :data:`GP_NOISE_FLOOR` (1 %) so that a
    noise-free simulation still has a well-conditioned GP.
    """
    noise = float(noise)
    if not (math.isfinite(noise) and noise >= 0):
        raise ConfigError(f"noise is a standard deviation (fraction of the range) and must be >= 0; got {noise!r}")
    return max(noise, GP_NOISE_FLOOR)


def parse_override(text: str) -> tuple[str, str]:
    """``"model.lengthscale=3.5e-3"`` -> ``("model.lengthscale", "3.5e-3")``."""
    key, sep, value = str(text).partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set expects KEY=VALUE (e.g. model.lengthscale=3.5e-3); got {text!r}")
    return key, value.strip()


def _convert(value: str, annotation: Any, key: str) -> Any:
    """``value`` (text) converted to the field type ``annotation``."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and value.lower() in ("none", "null", ""):
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(value, a, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"--set {key}: cannot read {value!r} as {annotation}")
    if origin is typing.Literal:
        for a in args:
            if str(a) == value:
                return a
        raise ConfigError(f"--set {key}: expected one of {', '.join(map(str, args))}; got {value!r}")
    if origin in (tuple, list):
        items = [v.strip() for v in value.split(",") if v.strip()] if value else []
        inner = args[0] if args else str
        return tuple(_convert(v, inner, key) for v in items)
    if annotation is bool:
        low = value.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"--set {key}: expected true or false; got {value!r}")
    if annotation is int:
        try:
            return int(value)
        except ValueError:
            raise ConfigError(f"--set {key}: expected an integer; got {value!r}") from None
    if annotation is float:
        try:
            return float(value)
        except ValueError:
            raise ConfigError(f"--set {key}: expected a number; got {value!r}") from None
    if annotation is str:
        return value
    if annotation is Any:
        try:
            return json.loads(value)
        except ValueError:
            return value
    raise ConfigError(f"--set {key}: fields of type {annotation} cannot be set from the command line")


def _set_path(obj: Any, path: list[str], value: str, full: str) -> Any:
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        raise ConfigError(f"--set {full}: {'.'.join(path)} is not a configuration section")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    name = path[0]
    if name not in fields:
        raise ConfigError(f"--set {full}: unknown key {name!r}; expected one of {', '.join(sorted(fields))}")
    hints = typing.get_type_hints(type(obj))
    current = getattr(obj, name)
    if len(path) > 1:
        new = _set_path(current, path[1:], value, full)
    elif dataclasses.is_dataclass(current) and not isinstance(current, type):
        raise ConfigError(f"--set {full}: {name!r} is a section; set one of its keys ({name}.KEY=VALUE)")
    else:
        new = _convert(value, hints[name], full)
    return dataclasses.replace(obj, **{name: new})


def apply_overrides(config: T, overrides: Iterable[str]) -> T:
    """``config`` (a frozen dataclass tree) with each ``KEY=VALUE`` applied in order.

    Keys are dotted paths into the tree (``model.lengthscale``, ``level.alpha``,
    ``seed``); values are read by the field's type (numbers, ``true``/``false``,
    ``none``, comma-separated tuples). Each replaced section is validated by its own
    ``__post_init__``, so a bad value fails with the section's message.
    """
    for text in overrides:
        key, value = parse_override(text)
        config = _set_path(config, key.split("."), value, key)
    return config


def _check_kernel_names(name: str, value: object, *, choice: bool) -> None:
    """``value`` is None or a tuple of distinct kernel names (at least two for a ``choice``)."""
    if value is None:
        return
    if not (isinstance(value, tuple) and len(value) >= (2 if choice else 0) and all(isinstance(k, str) for k in value)
            and len(set(value)) == len(value)):
        need = "at least two distinct kernel names" if choice else "a tuple of distinct kernel names"
        raise ConfigError(f"{name} must be None or {need}; got {value!r}")
    bad = [k for k in value if k not in KERNELS]
    if bad:
        raise ConfigError(f"{name}: unknown kernel(s) {bad}; expected names from {', '.join(KERNELS)}")


def _positive_or_none(name: str, value: object, what: str) -> None:
    if value is not None and not (isinstance(value, int | float) and not isinstance(value, bool)
                                  and math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be None or {what}; got {value!r}")


@dataclass(frozen=True)
class ModelConfig:
    """The GP: kernel, hyperparameters and mean.

    ``lengthscale`` metres (or an ``(lx, ly)`` pair); ``signal_std`` and ``noise_std``
    fractions of the observed range (set ``noise_std`` to the probe's characterised noise,
    :func:`gp_noise_for`). ``mean="zero"`` is the thesis's GP (a zero prior mean:
    unexplored tissue reverts to the healthy baseline when readings are given relative to
    it); for raw readings use ``"baseline"`` (a low quantile of the data).

    ``trend``: the GP gets a linear trend ``[1, x, y] beta`` with a vague prior (universal
    kriging; implies ``mean="linear"``), and the level, the region and the acquisition use
    the detrended mean ``mu - (H beta - beta_0)``.

    ``kernel_select``: candidate kernels (e.g. ``("se", "matern52")``); after every
    completed batch the model switches to the candidate with the largest log marginal
    likelihood of the data so far (the other hyperparameters unchanged; exact GP only).
    An SE kernel fits a smooth edge best but rings around corners at low noise; the
    evidence prefers Matern 5/2 exactly there.

    ``fit_hyperparameters``: refit the hyperparameters by marginal likelihood after every
    tell once 20 measurements are in.

    ``trend_select``: after every completed batch the session takes the trend model or
    the zero-mean model, whichever the evidence prefers (:mod:`palpate.gpas.evidence`;
    ``trend`` is then only the starting model; exact GP only).

    ``lengthscale_select``: candidate lengthscales (metres), chosen with the kernel (among
    ``kernel_select``, or the kernel alone) by the largest log marginal likelihood after
    every completed batch (:func:`palpate.gpas.evidence.select_hyperparameters`).

    ``drift``: a sliding probe's baseline moves between slides and along them. After
    every completed batch the drift-aware model (:func:`palpate.gp.drift.fit_drift`,
    each ``tell`` one slide) is fitted on the slides so far and chooses by evidence
    between no baseline, an offset per slide and a slowly varying baseline per slide;
    the GP then holds the drift-corrected readings (the points unchanged). Where the
    evidence chooses no baseline the GP keeps the readings as told.
    """

    kernel: str = "matern32"
    lengthscale: float | tuple[float, float] = 2.5e-3
    signal_std: float = 0.5
    noise_std: float = 0.05
    mean: MeanBasis = "zero"
    trend: bool = False
    kernel_select: tuple[str, ...] | None = None
    fit_hyperparameters: bool = False
    trend_select: bool = False
    lengthscale_select: tuple[float, ...] | None = None
    drift: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.lengthscale, list):
            object.__setattr__(self, "lengthscale", tuple(self.lengthscale))
        if isinstance(self.kernel_select, list):
            object.__setattr__(self, "kernel_select", tuple(self.kernel_select))
        if isinstance(self.lengthscale_select, list):
            object.__setattr__(self, "lengthscale_select", tuple(self.lengthscale_select))
        if self.lengthscale_select is not None and not (
                isinstance(self.lengthscale_select, tuple) and self.lengthscale_select
                and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0
                        for v in self.lengthscale_select)):
            raise ConfigError(f"model.lengthscale_select must be None or positive lengths in metres; "
                              f"got {self.lengthscale_select!r}")
        self.hyper()  # validates kernel, lengthscale, signal_std and noise_std
        if self.mean not in ("zero", "constant", "baseline", "linear"):
            raise ConfigError(f"model.mean must be zero, constant, baseline or linear; got {self.mean!r}")
        if not isinstance(self.trend, bool):
            raise ConfigError(f"model.trend must be true or false; got {self.trend!r}")
        if not isinstance(self.drift, bool):
            raise ConfigError(f"model.drift must be true or false; got {self.drift!r}")
        if not isinstance(self.trend_select, bool):
            raise ConfigError(f"model.trend_select must be true or false; got {self.trend_select!r}")
        if self.trend_select and self.mean != "zero":
            raise ConfigError(f"model.trend_select=True chooses between mean='zero' and a trend; got model.mean={self.mean!r}")
        if self.trend and self.mean not in ("zero", "linear"):
            raise ConfigError(f"model.trend=True uses mean='linear'; got model.mean={self.mean!r}")
        _check_kernel_names("model.kernel_select", self.kernel_select, choice=True)

    def hyper(self) -> GPHyperparameters:
        """The GP hyperparameters."""
        return GPHyperparameters(lengthscale=self.lengthscale, signal_std=self.signal_std, noise_std=self.noise_std,
                                 kernel=self.kernel)

    @property
    def gp_mean(self) -> MeanBasis:
        """The GP's mean basis (``"linear"`` with ``trend``)."""
        return "linear" if self.trend else self.mean

    @property
    def max_lengthscale(self) -> float:
        """The largest lengthscale, metres."""
        return float(max(self.lengthscale)) if isinstance(self.lengthscale, tuple) else float(self.lengthscale)


@dataclass(frozen=True)
class LevelConfig:
    """How the boundary level ``h`` is chosen (:mod:`palpate.gpas.levels`).

    ``rule``: ``"implicit"`` (the thesis's ``min mu + alpha (max mu - min mu)``),
    ``"known"`` (``known``, measurement units: a calibrated probe) or ``"plateau"`` (the
    data-driven midpoint of a sigmoid fit, starting from and falling back to the implicit
    level with ``alpha``).

    ``tilt`` (with the plateau rule; no effect with the others, which have no fit to
    measure against): after every completed batch, measure a linear drift of
    the readings on the healthy samples far from the boundary and, where it is
    significant, remove it from the mean and the values the level and the region are
    taken from (:mod:`palpate.gpas.tilt`): the level then follows the drift. Not with a
    trend model, which removes a drift itself.
    """

    rule: Literal["implicit", "known", "plateau"] = "implicit"
    alpha: float = 0.5
    known: float | None = None
    tilt: bool = False

    def __post_init__(self) -> None:
        if self.rule not in ("implicit", "known", "plateau"):
            raise ConfigError(f"level.rule must be 'implicit', 'known' or 'plateau'; got {self.rule!r}")
        if not (isinstance(self.alpha, int | float) and 0.0 < self.alpha < 1.0):
            raise ConfigError(f"level.alpha must be in (0, 1); got {self.alpha!r}")
        if self.known is not None and not (isinstance(self.known, int | float) and math.isfinite(self.known)):
            raise ConfigError(f"level.known must be None or a finite level; got {self.known!r}")
        if self.rule == "known" and self.known is None:
            raise ConfigError("level.rule='known' needs level.known")
        if not isinstance(self.tilt, bool):
            raise ConfigError(f"level.tilt must be true or false; got {self.tilt!r}")


@dataclass(frozen=True)
class StopConfig:
    """When a session stops before its last iteration.

    ``budget``: the most measurements in all. ``misclassified_mm2``: after any batch, stop
    once the expected misclassified area (mm^2) is below this. ``radius``: the area is
    taken over the grid points within this many (largest) lengthscales of the estimated
    boundary (``None``: the whole grid; see :mod:`palpate.gpas.confidence`).
    """

    budget: int | None = None
    misclassified_mm2: float | None = None
    radius: float | None = 2.0

    def __post_init__(self) -> None:
        if self.budget is not None and not (isinstance(self.budget, int) and not isinstance(self.budget, bool)
                                            and self.budget >= 1):
            raise ConfigError(f"stop.budget must be None or an integer >= 1; got {self.budget!r}")
        _positive_or_none("stop.misclassified_mm2", self.misclassified_mm2, "a positive area in mm^2")
        _positive_or_none("stop.radius", self.radius, "a positive number of lengthscales")


@dataclass(frozen=True)
class CoverageConfig:
    """Exploration at a stated scale: no tumor of radius ``min_radius`` or more left unseen.

    ``min_radius``: the smallest tumor the session is asked to find, metres (3 mm).
    ``bound``: the expected-area stopping rule may not stop the session while the
    hidden-tumor probability (:mod:`palpate.gpas.coverage`) is above this (``None``: no
    coverage rule). ``per_batch``: the most points of a batch that go to the most probable
    hidden disk (each pick only while the probability, updated for the batch's earlier
    picks, is still above ``bound``), in the last ``final_batches`` batches of the
    session's iterations or budget, and in every batch once the expected-area rule alone
    would stop it. The boundary-seeking acquisitions reduce the probability too, so the
    rule spends its points where, at the end, they are still needed.
    ``extra_batches``: when the iterations end with the probability above ``bound``, up
    to this many more batches of coverage picks only, each as small as the bound allows
    (the budget the rule needs beyond the protocol's, reported by the session's history
    as batches of kind ``"coverage"``).
    """

    min_radius: float = 3e-3
    bound: float | None = None
    per_batch: int = 5
    final_batches: int = 2
    extra_batches: int = 0

    def __post_init__(self) -> None:
        if not (isinstance(self.min_radius, int | float) and not isinstance(self.min_radius, bool)
                and math.isfinite(self.min_radius) and self.min_radius > 0):
            raise ConfigError(f"coverage.min_radius must be a positive length in metres; got {self.min_radius!r}")
        if self.bound is not None and not (isinstance(self.bound, int | float) and 0.0 < self.bound < 1.0):
            raise ConfigError(f"coverage.bound must be None or a probability in (0, 1); got {self.bound!r}")
        for name in ("per_batch", "final_batches", "extra_batches"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise ConfigError(f"coverage.{name} must be an integer >= 0; got {v!r}")


@dataclass(frozen=True)
class PathConfig:
    """How a batch and the probe's path through it are chosen.

    ``rule="points"``: the thesis's rule (the points alone, variance-only updates, then
    the shortest tour through them). ``rule="travel"``: the batch and its path chosen
    together (:mod:`palpate.gpas.travel`): each point's value includes the samples the
    probe takes sliding to it every ``spacing`` m, divided by the robot time, at
    ``speed`` m/s plus ``overhead_s`` per point; the next point is one of the
    acquisition's best ``candidates``; ``along`` weighs the along-path samples against
    the point itself (1: one effective sample per lengthscale of path).
    """

    rule: Literal["points", "travel"] = "points"
    speed: float = 5e-3
    spacing: float = 1e-3
    overhead_s: float = 1.0
    candidates: int = 64
    along: float = 1.0

    def __post_init__(self) -> None:
        if self.rule not in ("points", "travel"):
            raise ConfigError(f"path.rule must be 'points' or 'travel'; got {self.rule!r}")
        for name in ("speed", "spacing"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ConfigError(f"path.{name} must be a positive number (SI units); got {v!r}")
        v = self.overhead_s
        if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
            raise ConfigError(f"path.overhead_s must be a non-negative number of seconds; got {v!r}")
        v = self.along
        if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
            raise ConfigError(f"path.along must be a non-negative weight; got {v!r}")
        if not (isinstance(self.candidates, int) and not isinstance(self.candidates, bool) and self.candidates >= 1):
            raise ConfigError(f"path.candidates must be an integer >= 1; got {self.candidates!r}")

    def cost(self) -> TravelCost:
        """The robot's time model (:class:`palpate.gpas.travel.TravelCost`)."""
        from palpate.gpas.travel import TravelCost

        return TravelCost(speed=self.speed, spacing=self.spacing, overhead_s=self.overhead_s)


@dataclass(frozen=True)
class SessionConfig:
    """Everything that defines an adaptive palpation session (JSON-serialisable).

    Defaults are the thesis's simulation protocol (section 3.4): ILS-UCB, gamma = 0.5,
    alpha = 0.5, 5 random initial points, 10 iterations of batch 10, a 2.5 mm Matern 3/2
    GP.

    * ``algorithm``: an acquisition name or a schedule, ``"evr:2,misclassification"``
      (:func:`palpate.gpas.acquisition.parse_acquisition`).
    * ``model``, ``level``, ``stop``, ``coverage``: :class:`ModelConfig`,
      :class:`LevelConfig`, :class:`StopConfig`, :class:`CoverageConfig`.
    * ``interior_per_batch``: after the exploration (EVR) stages, the first this many
      points of each batch sample the estimated tumor's interior (the greedy score
      ``sigma * max(mu - h, 0)``) instead of the acquisition, while the plateau level is
      poorly determined (:mod:`palpate.gpas.picks`). Boundary-seeking samples hug the
      edge, so the inner plateau is extrapolated and the level drifts low at high noise;
      a few interior samples pin it.
    * ``region_needs_support``: the reported region keeps only the components of
      ``{mu > h}`` that contain a measurement above ``h``
      (:func:`palpate.gpas.boundary.supported_components`).
    """

    algorithm: str = "ils-ucb"
    gamma: float = 0.5
    batch_size: int = 10
    n_initial: int = 5
    initial: Literal["random", "grid"] = "random"
    iterations: int = 10
    seed: int = 0
    model: ModelConfig = field(default_factory=ModelConfig)
    level: LevelConfig = field(default_factory=LevelConfig)
    stop: StopConfig = field(default_factory=StopConfig)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    interior_per_batch: int = 0
    region_needs_support: bool = False
    path: PathConfig = field(default_factory=PathConfig)

    def __post_init__(self) -> None:
        try:
            parse_acquisition(self.algorithm, gamma=0.5)  # validates names and schedule syntax
        except ConfigError as exc:
            raise ConfigError(f"SessionConfig.algorithm {self.algorithm!r}: {exc}") from exc
        if not (isinstance(self.gamma, int | float) and 0.0 <= self.gamma <= 1.0):
            raise ConfigError(f"gamma must be in [0, 1]; got {self.gamma!r}")
        for name in ("batch_size", "n_initial"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ConfigError(f"{name} must be an integer >= 1; got {v!r}")
        if not (isinstance(self.iterations, int) and self.iterations >= 0):
            raise ConfigError(f"iterations must be an integer >= 0; got {self.iterations!r}")
        if self.initial not in ("random", "grid"):
            raise ConfigError(f"initial must be 'random' or 'grid'; got {self.initial!r}")
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool)):
            raise ConfigError(f"seed must be an integer; got {self.seed!r}")
        for name, cls in (("model", ModelConfig), ("level", LevelConfig), ("stop", StopConfig),
                          ("coverage", CoverageConfig), ("path", PathConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"{name} must be a {cls.__name__}; got {type(getattr(self, name)).__name__}")
        if self.stop.budget is not None and self.stop.budget < self.n_initial:
            raise ConfigError(f"stop.budget must be None or an integer >= n_initial ({self.n_initial}); got {self.stop.budget!r}")
        if not (isinstance(self.interior_per_batch, int) and not isinstance(self.interior_per_batch, bool)
                and 0 <= self.interior_per_batch < self.batch_size):
            raise ConfigError(f"interior_per_batch must be an integer in [0, batch_size = {self.batch_size}); "
                              f"got {self.interior_per_batch!r}")
        if not isinstance(self.region_needs_support, bool):
            raise ConfigError(f"region_needs_support must be true or false; got {self.region_needs_support!r}")

    def acquisition(self) -> Acquisition | Schedule:
        """A fresh acquisition (or schedule) for one session."""
        return parse_acquisition(self.algorithm, gamma=self.gamma)

    @property
    def total_measurements(self) -> int:
        return self.n_initial + self.iterations * self.batch_size

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly nested dict (tuples as lists); :meth:`from_dict` reads it back."""
        def plain(v: Any) -> Any:
            if isinstance(v, tuple | list):
                return [plain(x) for x in v]
            if isinstance(v, dict):
                return {k: plain(x) for k, x in v.items()}
            return v

        return plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SessionConfig:
        """The config of a dict made by :meth:`to_dict` (sections may be left out; unknown
        keys raise ``ConfigError`` naming them)."""
        if not isinstance(d, Mapping):
            raise ConfigError(f"a session config is a table/object; got {type(d).__name__}")
        out = _from_flat(d) if ("hyper" in d or isinstance(d.get("level"), str)) else dict(d)
        _check_keys("session config", out, cls)
        for name, sub in (("model", ModelConfig), ("level", LevelConfig), ("stop", StopConfig),
                          ("coverage", CoverageConfig), ("path", PathConfig)):
            if name in out:
                part = out[name]
                if not isinstance(part, Mapping):
                    raise ConfigError(f"session config {name!r} must be a table/object; got {part!r}")
                _check_keys(f"session config {name!r}", part, sub)
                out[name] = sub(**part)
        return cls(**out)


#: Keys of the flat layout that sessions recorded before the tree was introduced wrote,
#: as ``(section, key)`` in the tree.
_FLAT_KEYS: Mapping[str, tuple[str, str]] = {
    "mean": ("model", "mean"),
    "bias_aware": ("model", "trend"),
    "kernel_select": ("model", "kernel_select"),
    "fit_hyperparameters": ("model", "fit_hyperparameters"),
    "level": ("level", "rule"),
    "alpha": ("level", "alpha"),
    "known_level": ("level", "known"),
    "budget": ("stop", "budget"),
    "stop_mm2": ("stop", "misclassified_mm2"),
    "confidence_radius": ("stop", "radius"),
}
#: Flat keys with no place in the tree, and the only value a recorded session may hold.
_FLAT_FIXED: Mapping[str, Any] = {
    "level_freeze_after": None, "level_refit_final": False, "level_keep_best": False, "level_max_rel_std": None,
    "level_hold_last_good": False, "level_saturate_above": 0.05, "level_saturate_residual_tol": 0.05,
    "level_loo": False, "interior_above": 0.01, "level_start": "clipped",
}
#: Flat keys that are report-time settings now (passed to ``Session.confident_sets``).
_FLAT_REPORT = ("delta", "confidence_kernels")


def _from_flat(d: Mapping[str, Any]) -> dict[str, Any]:
    """A recorded session config in the flat layout, as a tree dict."""
    out: dict[str, Any] = {"model": {}, "level": {}, "stop": {}}
    for k, v in d.items():
        if k == "hyper":
            if not isinstance(v, Mapping):
                raise ConfigError(f"session config 'hyper' must be a table/object; got {v!r}")
            out["model"].update(v)
        elif k in _FLAT_KEYS:
            sec, key = _FLAT_KEYS[k]
            out[sec][key] = v
        elif k in _FLAT_FIXED:
            if v != _FLAT_FIXED[k]:
                raise ConfigError(f"session config key {k!r} = {v!r} is no longer supported (only {_FLAT_FIXED[k]!r})")
        elif k not in _FLAT_REPORT:
            out[k] = v
    return out


def _check_keys(what: str, d: Mapping[str, Any], cls: type) -> None:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise ConfigError(f"unknown {what} key(s): {', '.join(sorted(unknown))}; expected a subset of {', '.join(sorted(known))}")
