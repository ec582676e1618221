"""Gaussian Process Adaptive Sampling as an ask/tell loop.

``Session.ask()`` returns the next batch of surface points in visiting order (a tour from
the probe's current position); the caller measures them (a simulator, a robot, a replay)
and ``Session.tell(points, values)``s the readings, which may include any number of
extra along-path samples. The slow step belongs to the caller, and the session's state
is its configuration plus the ordered list of what it was told, so replaying those tells
into a new session reproduces it exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from shapely.geometry.base import BaseGeometry

from palpate.errors import ConfigError, DataError, GeometryError, NoContrastError
from palpate.geometry import Shape, Workspace, as_points
from palpate.gp.model import GaussianProcess
from palpate.gp.protocol import GridModel
from palpate.gpas.acquisition import Acquisition, Schedule, UpdatingAcquisition, make_acquisition
from palpate.gpas.boundary import (
    MIN_CONTRAST,
    BoundaryMetrics,
    evaluate,
    region,
    supported_components,
)
from palpate.gpas.confidence import (
    ConfidentSets,
    posterior_confident_sets,
    posterior_misclassified_area,
)
from palpate.gpas.config import SessionConfig
from palpate.gpas.coverage import coverage_batch, coverage_score, hidden_tumor_probability
from palpate.gpas.evidence import prefer_trend, select_hyperparameters
from palpate.gpas.levels import LevelRule, PlateauLevel, make_level_rule
from palpate.gpas.picks import batch_score, interior_count, select_kernel
from palpate.gpas.planning import Batch, Tour, plan_tour, select_batch
from palpate.gpas.plateau import PlateauFit, signed_distance_to_level
from palpate.gpas.slides import SlideDrift
from palpate.gpas.snapshot import Level, Posterior
from palpate.gpas.tilt import TILT_CHI2, Tilt, estimate_tilt
from palpate.gpas.travel import select_travel_batch

__all__ = ["Session", "Plan", "WHOLE_GRID_POINTS"]

#: Grid points with joint posterior draws for confident sets over the whole workspace.
WHOLE_GRID_POINTS = 600

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Plan:
    """What ``ask()`` returns: the points to measure, in visiting order.

    ``points`` (k, 2) metres; ``tour_length`` metres from ``start``; ``iteration`` is 0 for
    the initial design and 1.. for adaptive batches; ``kind`` is ``"initial"`` or
    ``"adaptive"``; ``level`` the boundary level the batch was chosen for.
    """

    points: F64
    tour_length: float
    iteration: int
    kind: str
    start: F64 | None
    level: float | None = None

    def __len__(self) -> int:
        return len(self.points)


@dataclass
class _Pending:
    plan: Plan
    batch: Batch | None


class Session:
    """An adaptive palpation session over ``workspace`` (see the module docstring).

    Parameters
    ----------
    workspace:
        The search region; its grid holds the candidates.
    config:
        :class:`SessionConfig`.
    start:
        The probe's position (2,), metres, before the first tour; defaults to the
        workspace's lower-left corner.
    level_rule, acquisition:
        Override the config's level rule or acquisition.
    """

    def __init__(
        self,
        workspace: Workspace,
        config: SessionConfig | None = None,
        *,
        start: ArrayLike | None = None,
        level_rule: LevelRule | None = None,
        acquisition: Acquisition | Schedule | None = None,
        gp: GridModel | None = None,
    ) -> None:
        self.workspace = workspace
        self.config = config or SessionConfig()
        cfg = self.config
        if cfg.batch_size > workspace.nx * workspace.ny:
            raise ConfigError(
                f"batch_size {cfg.batch_size} is larger than the {workspace.nx * workspace.ny} grid candidates"
            )
        if cfg.n_initial > workspace.nx * workspace.ny:
            raise ConfigError(f"n_initial {cfg.n_initial} is larger than the grid")
        self.gp: GridModel = gp or GaussianProcess(
            cfg.model.hyper(), grid=workspace.grid, mean=cfg.model.gp_mean, bounds=workspace.bounds
        )
        if cfg.model.kernel_select is not None and not isinstance(self.gp, GaussianProcess):
            raise ConfigError(f"model.kernel_select needs the exact GaussianProcess; the session uses {type(self.gp).__name__}")
        if (cfg.model.trend or cfg.model.trend_select) and not isinstance(self.gp, GaussianProcess):
            raise ConfigError(f"model.trend needs the exact GaussianProcess; the session uses {type(self.gp).__name__}")
        #: Whether the GP has a linear trend now (``model.trend_select`` may change it).
        self.trend: bool = cfg.model.trend
        #: The drift of the readings removed from the posterior (``level.tilt``), or None.
        self.tilt: Tilt | None = None
        self.acquisition = acquisition or cfg.acquisition()
        self.level_rule: LevelRule = level_rule or make_level_rule(cfg.level)
        self.iteration = 0
        self.position: F64 = (
            np.array(workspace.origin, dtype=np.float64) if start is None else as_points(start, name="start")[0]
        )
        self._chosen = np.zeros(workspace.nx * workspace.ny, dtype=bool)
        self._pending: _Pending | None = None
        self.history: list[dict[str, Any]] = []
        self._visited: list[F64] = []
        self.path_length = 0.0
        self._rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 1]))
        self.stopped: str | None = None
        self._posterior: Posterior | None = None
        self._level: tuple[int, Level] | None = None
        self._cover_now = False
        self._hidden: tuple[int, float] | None = None
        #: The drift-aware model on the told slides (``model.drift``), or None.
        self.slide_drift: SlideDrift | None = SlideDrift() if cfg.model.drift else None

    # --- state ---------------------------------------------------------------------
    @property
    def n_measurements(self) -> int:
        return self.gp.n

    @property
    def done(self) -> bool:
        """True once the initial design and ``config.iterations`` batches were told, or a
        stopping rule (``stop.budget``, ``stop.misclassified_mm2``) fired; ``stopped`` then
        says why."""
        if self.stopped is not None:
            return True
        if self.iteration > self.config.iterations:
            return not self._coverage_extends()
        return False

    def _coverage_extends(self) -> bool:
        """Whether an extra batch of coverage picks follows the last iteration
        (``coverage.extra_batches`` not used up, the hidden-tumor probability above
        ``coverage.bound``)."""
        cov = self.config.coverage
        if cov.bound is None or self.iteration > self.config.iterations + cov.extra_batches:
            return False
        if self._pending is not None:
            return True
        if self._hidden is None or self._hidden[0] != self.gp.version:
            self._hidden = (self.gp.version, self.hidden_tumor_probability())
        return self._hidden[1] > cov.bound

    def _check_stop(self) -> None:
        stop = self.config.stop
        if stop.budget is not None and self.gp.n >= stop.budget:
            self.stopped = f"budget of {stop.budget} measurements reached"
            return
        if stop.misclassified_mm2 is not None and self.iteration >= 1:
            lvl = self._level_or_none()
            if lvl is None:
                return
            area = posterior_misclassified_area(self.posterior(), lvl, radius=self.radius_m(stop.radius))
            if area * 1e6 < stop.misclassified_mm2:
                bound = self.config.coverage.bound
                if bound is not None and self.hidden_tumor_probability() > bound:
                    self._cover_now = True  # a tumor could still hide in unexplored tissue: look first
                    return
                self.stopped = f"expected misclassified area {area * 1e6:.3f} mm^2 < {stop.misclassified_mm2:g} mm^2"

    @property
    def visited(self) -> F64:
        """Every told point (m, 2), metres, in the order it was told (the probe's path)."""
        return np.vstack(self._visited) if self._visited else np.empty((0, 2))

    def posterior(self) -> Posterior:
        """A frozen snapshot of the current posterior (what level rules and reports read).

        Its ``mean`` is the posterior mean, or with ``model.trend`` the detrended mean
        ``mu - (H beta - beta_0)`` (the fitted tilt removed, its offset kept); with
        ``level.tilt`` the measured drift :attr:`tilt` is removed from it and the values.
        """
        if self._posterior is None or self._posterior.version != self.gp.version:
            self._posterior = Posterior.of(self.gp, self.workspace, trend=self.trend, drift=self.tilt)
        return self._posterior

    def mean_for_level(self) -> F64:
        """The grid mean (N,) the level and region are taken from (``posterior().mean``)."""
        return self.posterior().mean

    def radius_m(self, lengthscales: float | None) -> float | None:
        """``lengthscales`` of the configured (largest) lengthscale, in metres (``None`` stays)."""
        return None if lengthscales is None else float(lengthscales) * self.config.model.max_lengthscale

    def level_estimate(self) -> Level:
        """The current :class:`palpate.gpas.snapshot.Level` (raises ``NoContrastError``
        without contrast)."""
        if self.gp.n == 0:
            raise NoContrastError("no measurements yet: boundary not estimated")
        y = self.gp.y
        lo, hi = float(y.min()), float(y.max())
        if hi - lo <= MIN_CONTRAST * max(1.0, abs(lo), abs(hi)):
            raise NoContrastError(
                f"no contrast: all {len(y)} measurements equal {lo:.6g} (probe never in contact, or a phantom "
                "without contrast): boundary not estimated"
            )
        if self._level is None or self._level[0] != self.gp.version:
            self._level = (self.gp.version, self.level_rule(self.posterior()))
        return self._level[1]

    def level(self) -> float:
        """Current boundary level ``h`` (raises ``NoContrastError`` without contrast)."""
        return float(self.level_estimate().value)

    def region(self) -> BaseGeometry:
        """The current estimate ``{mu > h}`` as shapely polygons.

        With ``region_needs_support``, only its components that contain a measurement
        above ``h`` (:func:`palpate.gpas.boundary.supported_components`).
        """
        h = self.level()
        post = self.posterior()
        est = region(post.mean, self.workspace, h)
        if self.config.region_needs_support and post.n:
            est = supported_components(est, post.X, post.values, h)
        return est

    def metrics(self, truth: Shape) -> BoundaryMetrics:
        """Boundary error against a known tumor."""
        return evaluate(self.region(), truth, self.workspace)

    def hidden_tumor_probability(self) -> float:
        """The bound on the probability that a stiff disk of ``coverage.min_radius`` lies
        outside the estimated region (:func:`palpate.gpas.coverage.hidden_tumor_probability`;
        1.0 before there is a level)."""
        try:
            lvl = self.level_estimate()
        except NoContrastError:
            return 1.0
        post = self.posterior()
        return hidden_tumor_probability(post.mean, post.sigma, self.workspace, float(lvl.value),
                                        radius=self.config.coverage.min_radius, level_std=float(lvl.std or 0.0))

    def confident_sets(
        self,
        *,
        delta: float = 0.05,
        radius: float | None = 2.0,
        kernels: tuple[str, ...] | None = None,
        method: str = "simultaneous",
        rng: np.random.Generator | int | None = 0,
    ) -> ConfidentSets:
        """Confident sets of the current estimate at ``1 - delta``
        (:func:`palpate.gpas.confidence.posterior_confident_sets`); ``radius`` in (largest)
        lengthscales around the estimated boundary (``None``: the whole grid); a method's
        defaults are in :attr:`palpate.gpas.methods.Method.confidence`. Over the whole
        grid (``radius=None``) the margin farther than 2 lengthscales from the estimated
        boundary is also returned as ``unknown`` (unexplored tissue, neither inside nor
        outside), and the band's joint draws take :data:`WHOLE_GRID_POINTS` grid points
        (the most ambiguous half, then a stride over the rest)."""
        return posterior_confident_sets(self.posterior(), self.level_estimate(), delta=delta, method=method, rng=rng,
                                        radius=self.radius_m(radius), kernels=kernels,
                                        unknown_beyond=self.radius_m(2.0) if radius is None else None,
                                        max_points=WHOLE_GRID_POINTS if radius is None else 1500)

    # --- ask / tell ------------------------------------------------------------------
    def ask(self, *, start: ArrayLike | None = None) -> Plan:
        """The next points to measure, in visiting order (idempotent until ``tell``).

        ``start`` (2,) overrides the probe's position the tour starts from.
        """
        if self._pending is not None and start is None:
            return self._pending.plan
        if self.done:
            raise ConfigError(f"the session is complete ({self.config.iterations} iterations); nothing to ask")
        s = self.position if start is None else as_points(start, name="start")[0]
        batch: Batch | None
        tour: Tour | None = None
        lvl: float | None = None
        extra = None
        if self.iteration > self.config.iterations and (lvl0 := self._level_or_none()) is not None:
            cov = self.config.coverage
            assert cov.bound is not None
            size = self.config.batch_size
            if self.config.stop.budget is not None:
                size = min(size, self.config.stop.budget - self.gp.n)
            extra = coverage_batch(self.gp, self.mean_for_level(), self.workspace, lvl0, radius=cov.min_radius,
                                   bound=cov.bound, size=size, allowed=~self._chosen,
                                   level_std=float(self.level_estimate().std or 0.0))
        if extra is not None:
            batch, kind, lvl = extra, "coverage", self._level_or_none()
        elif self.iteration == 0 and self.gp.n == 0:
            pts, idx = self._initial_design()
            batch = Batch(points=pts, indices=idx, fantasy=None)
            kind = "initial"
        else:
            lvl = self._level_or_none()
            allowed = ~self._chosen
            if self.config.batch_size > int(allowed.sum()):
                raise ConfigError("no candidates left to choose")
            # Without contrast the level is undefined: explore (EVR) until there is one.
            acq = self.current_acquisition() if lvl is not None else make_acquisition("evr")
            h = lvl if lvl is not None else 0.0
            if isinstance(acq, UpdatingAcquisition):
                acq.update(self.mean_for_level(), self.gp.grid_std, level=h)
            size = self.config.batch_size
            if self.config.stop.budget is not None:
                size = min(size, self.config.stop.budget - self.gp.n)
            k_in = 0
            if lvl is not None:
                k_in = interior_count(self.config.interior_per_batch, acq, self.level_estimate(),
                                      plateau=isinstance(self.level_rule, PlateauLevel))
            score_fn: Callable[[F64, F64], F64] | None = None
            if self.trend or k_in:
                score_fn = batch_score(acq, self.mean_for_level(), self.gp.scale, h, k_in)
            cov = self.config.coverage
            if cov.bound is not None and cov.per_batch and lvl is not None and acq.name != "evr" and self._coverage_due():
                base = score_fn or batch_score(acq, self.mean_for_level(), self.gp.scale, h, 0)
                score_fn = coverage_score(base, self.mean_for_level(), self.workspace, h, radius=cov.min_radius,
                                          bound=cov.bound, per_batch=cov.per_batch,
                                          level_std=float(self.level_estimate().std or 0.0))
            if self.config.path.rule == "travel" and lvl is not None and score_fn is None:
                batch, tour = select_travel_batch(self.gp, acq, h, size, workspace=self.workspace, start=s,
                                                  cost=self.config.path.cost(), allowed=allowed,
                                                  candidates=self.config.path.candidates, along=self.config.path.along)
            else:
                batch = select_batch(self.gp, acq, h, size, allowed=allowed, score_fn=score_fn)
            kind = "adaptive" if self.iteration > 0 else "initial"
        if tour is None:
            tour = plan_tour(batch.points, start=s)
        plan = Plan(points=tour.points, tour_length=tour.length, iteration=self.iteration, kind=kind, start=s, level=lvl)
        self._pending = _Pending(plan, batch)
        return plan

    def current_acquisition(self) -> Acquisition:
        """The acquisition for the next batch (a schedule's current stage)."""
        if isinstance(self.acquisition, Schedule):
            return self.acquisition.at(max(self.iteration, 1))
        return self.acquisition

    def _coverage_due(self) -> bool:
        """Whether the next batch may spend points on the coverage rule: one of the last
        ``coverage.final_batches`` batches (of the iterations or of the budget), or the
        expected-area rule alone would have stopped the session."""
        cfg = self.config
        left = cfg.iterations - self.iteration + 1
        if cfg.stop.budget is not None:
            left = min(left, math.ceil((cfg.stop.budget - self.gp.n) / cfg.batch_size))
        return self._cover_now or left <= cfg.coverage.final_batches

    def _level_or_none(self) -> float | None:
        try:
            return self.level()
        except NoContrastError:
            return None

    def _initial_design(self) -> tuple[F64, NDArray[np.intp]]:
        grid = self.workspace.grid
        k = self.config.n_initial
        if self.config.initial == "random":
            idx = self._rng.choice(len(grid), size=k, replace=False)
        else:
            nxs = max(1, round(math.sqrt(k * self.workspace.width / self.workspace.height)))
            nys = max(1, math.ceil(k / nxs))
            gx = np.linspace(0, self.workspace.nx - 1, nxs + 2)[1:-1].round().astype(int)
            gy = np.linspace(0, self.workspace.ny - 1, nys + 2)[1:-1].round().astype(int)
            idx = np.array([iy * self.workspace.nx + ix for iy in gy for ix in gx])[:k]
        idx = np.asarray(idx, dtype=np.intp)
        return np.asarray(grid[idx]), idx

    def tell(
        self, points: ArrayLike, values: ArrayLike, *, position: ArrayLike | None = None, complete: bool = False
    ) -> None:
        """Give the session measurements ``values`` (m,) at ``points`` (m, 2) metres.

        The points of the pending plan, plus any along-path samples, may be told in one
        call or several; the plan counts as done once all its points were told. Rejected
        input (NaN, Inf, wrong shapes, points outside the workspace) raises
        ``DataError``/``GeometryError`` and leaves the session unchanged. ``position`` is
        the probe's position after measuring (defaults to the last point told).
        ``complete=True`` marks the pending plan as done even though its exact points were
        not told: a robot reaches each target only within its positioning error, so it
        tells the measured positions instead.
        """
        try:
            P = as_points(points)
        except GeometryError as exc:
            raise DataError(str(exc)) from exc
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if len(v) != len(P):
            raise DataError(f"tell got {len(P)} points but {len(v)} values")
        if len(P) == 0:
            raise DataError("tell got no measurements")
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            raise DataError(f"measurement {i} at {P[i].tolist()} is {v[i]!r}; values must be finite (nothing was told)")
        inside = self.workspace.contains(P, tol=1e-9)
        if not inside.all():
            i = int(np.argmin(inside))
            raise DataError(f"point {i} {P[i].tolist()} m lies outside the workspace {self.workspace.bounds}")
        pend = self._pending
        fantasy = None
        if pend is not None and pend.batch is not None and pend.batch.fantasy is not None and len(P) == len(pend.plan.points):
            fantasy = pend.batch.fantasy
        n0 = self.gp.n
        self.gp.add(P, v, fantasy=fantasy)
        self._visited.append(P.copy())
        if self.slide_drift is not None:
            self.slide_drift.told(P, v, gp_points=self.gp.X[n0:], gp_values=self.gp.y[n0:])
        if self.config.model.fit_hyperparameters and self.gp.n >= 20:
            self.gp.fit_hyperparameters(rng=self.config.seed + self.iteration)
        # Which planned points are now covered?
        if pend is not None:
            told = {p.tobytes() for p in P}
            remaining = [] if complete else [q for q in pend.plan.points if q.tobytes() not in told]
            if pend.batch is not None:
                self._chosen[pend.batch.indices] = True
            if not remaining:
                if self.slide_drift is not None:
                    self.slide_drift.refit(self.gp)  # the corrected targets (set_targets: a new version)
                if self.config.model.trend_select and isinstance(self.gp, GaussianProcess):
                    self._select_trend()
                mc = self.config.model
                if mc.lengthscale_select is not None and isinstance(self.gp, GaussianProcess):
                    select_hyperparameters(self.gp, mc.kernel_select, mc.lengthscale_select)
                elif mc.kernel_select is not None and isinstance(self.gp, GaussianProcess):
                    select_kernel(self.gp, mc.kernel_select)
                if self.config.level.tilt:
                    self._update_tilt()
                self.history.append(
                    {
                        "iteration": pend.plan.iteration,
                        "kind": pend.plan.kind,
                        "n_planned": len(pend.plan.points),
                        "tour_length": pend.plan.tour_length,
                        "level": pend.plan.level,
                        "n_measurements": self.gp.n,
                        "kernel": getattr(getattr(self.gp, "hyper", None), "kernel", None),
                        "trend": self.trend,
                        "tilt": None if self.tilt is None else list(self.tilt.slope),
                        **({"drift": self.slide_drift.fit.model if self.slide_drift.fit else None}
                           if self.slide_drift is not None else {}),
                    }
                )
                self.path_length += pend.plan.tour_length
                self.iteration += 1
                self._pending = None
                self._check_stop()
            else:
                # Partial: keep the rest pending but drop the now-stale fantasy.
                rest = np.array(remaining)
                self._pending = _Pending(
                    Plan(rest, pend.plan.tour_length, pend.plan.iteration, pend.plan.kind, pend.plan.start, pend.plan.level),
                    None,
                )
        self.position = P[-1].copy() if position is None else as_points(position, name="position")[0]

    def _select_trend(self) -> None:
        """Take the trend or the zero-mean model, whichever the evidence prefers
        (:func:`palpate.gpas.evidence.prefer_trend`); the GP is rebuilt on the same data
        when the choice changes."""
        gp = self.gp
        assert isinstance(gp, GaussianProcess)
        if gp.n < 10:
            return
        want = prefer_trend(gp, self.workspace.bounds, current=self.trend)
        if want == self.trend:
            return
        new = GaussianProcess(gp.hyper, grid=self.workspace.grid, mean="linear" if want else "zero",
                              bounds=self.workspace.bounds, rows_dtype=gp.rows_dtype.name)  # type: ignore[arg-type]
        new.add(gp.X, gp.y)
        new.version = gp.version + 1
        self.gp = new
        self.trend = want

    def _update_tilt(self) -> None:
        """Measure the drift of the readings on the healthy samples far from the current
        boundary (:func:`palpate.gpas.tilt.estimate_tilt`) and keep it when significant
        (:data:`palpate.gpas.tilt.TILT_CHI2`); none with a trend model or without an
        accepted plateau fit. A change of the drift changes the posterior's version."""
        new: Tilt | None = self.tilt
        if self.trend:
            new = None
        else:
            try:
                lvl = self.level_estimate()
            except NoContrastError:
                return
            if not isinstance(lvl.fit, PlateauFit):
                return
            post = self.posterior()
            d = signed_distance_to_level(post.X, post.mean, self.workspace, float(lvl.value))
            est = estimate_tilt(post.X, post.values, d, lvl.fit, self.workspace.bounds, current=self.tilt)
            new = est if est.chi2 > TILT_CHI2 else None
        if new is None and self.tilt is None:
            return
        self.tilt = new
        self.gp.version += 1  # the posterior's mean and values change with the drift

    def state(self) -> dict[str, Any]:
        """A JSON-friendly summary of the session's progress."""
        return {
            "iteration": self.iteration,
            "n_measurements": self.gp.n,
            "path_length_m": self.path_length,
            "done": self.done,
            "stopped": self.stopped,
            "config": self.config.to_dict(),
        }
