"""Table 3.2 of the thesis: the physical protocol, on the simulated dVRK.

For each phantom (a 1.84 cm^2 disk and a 3.84 cm^2 horseshoe in a 5.4 x 4.9 cm region;
:data:`palpate.tissue.phantoms.PHYSICAL_PHANTOMS`) every row is a
:class:`~palpate.runs.spec.RunSpec` of the physical protocol (:mod:`palpate.runs.protocol`)
run by the same runner as ``palpate session run`` (:func:`palpate.runs.runner.drive`) on a
fresh simulated setup (robot, tilted phantom, registration from four corner contacts, as
on the dVRK), on the registered region:

* **raster**: a continuous raster in contact, rows 2 mm apart at 5 mm/s, mapped by linear
  interpolation over the Delaunay triangulation (the thesis's map; the exact GP cannot
  hold ~10,000 samples on the grid within its memory budget). It is sampled at the
  thesis's raster density (``raster_spacing``, 1/7 mm: 9,965 samples over its raster),
  and also at one sample per mm for comparison.
* **raster +lag**: the same raster samples, each placed where the probe was at the centre
  of its filter window (:func:`palpate.probe.lag.place_at_filter_centre`).
* **ILS-UCB**: the physical protocol's adaptive session with the thesis's batch rule
  (points only; 16 initial points on a uniform grid, 20 batches of 10, alpha = 0.7,
  gamma = 0.5), sliding between the points at 5 mm/s with every along-path sample (1 per
  mm) told to the GP at its reported position; ``trials`` trials differing in the
  session's and the probe's seeds.
* **travel+lag**: the same session with travel-aware batches (:mod:`palpate.gpas.travel`,
  the protocol's default) and every along-path sample told at its lag-corrected position.
* **travel+plateau**: travel-aware batches with lag correction and the data-driven level
  (:func:`palpate.runs.protocol.travel_session_config`: the plateau level, the midpoint
  of the sigmoid fitted to the samples, instead of alpha = 0.7, and ILS-UCB with
  gamma = 0.8), the row the claims are checked on.

The simulated probe reproduces the PALP's 50-sample moving average at 300 Hz
(``filter_window``), so every reading lags the tip by 81.7 ms (0.41 mm at 5 mm/s).
Reported per method: measurements (and selected points), path length, palpation time
(simulated clock, at 5 mm/s) and the symmetric-difference error (% of 26.46 cm^2), beside
the thesis's numbers; and for each trial the error against robot time (after each batch,
or each fifth of the raster), the curves of :func:`palpate.plots.plot_error_time`.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import click
import numpy as np

from palpate.errors import ConfigError, PalpateError
from palpate.geometry import Shape
from palpate.gpas.boundary import evaluate
from palpate.probe.lag import filter_lag, place_at_filter_centre
from palpate.runs import protocol
from palpate.runs.maps import delaunay_map, map_region
from palpate.runs.protocol import TRAVEL_GAMMA, TRAVEL_LEVEL, physical_session_config
from palpate.runs.runner import RunOutcome, drive, open_world
from palpate.runs.spec import ProbeSpec, RobotSpec, RunSpec, TissueSpec

__all__ = ["THESIS_TABLE32", "METHODS", "Table32Config", "MethodResult", "run_table32", "claims"]

#: Thesis Table 3.2 (symmetric difference, % of 26.46 cm^2) and the counts it quotes.
THESIS_TABLE32: dict[str, dict[str, Any]] = {
    "disk": {"raster": 3.60, "raster_n": 9965, "ils_mean": 1.87, "ils_std": 1.25, "ils_trials": [0.92, 2.99, 3.48, 1.01, 0.97]},
    "horseshoe": {"raster": 3.73, "raster_n": 11774, "ils_mean": 6.76, "ils_std": 1.21, "ils_trials": [5.73, 5.68, 6.67, 7.08, 8.65]},
}


@dataclass(frozen=True)
class Table32Config:
    """Options of :func:`run_table32` (SI units; defaults: :mod:`palpate.runs.protocol`).

    ``noise``: probe noise as a fraction of the stiffness range; ``position_error``: the
    simulated dVRK's RMS positioning error, m; ``grid``: candidate grid per axis;
    ``model``: the GP fusing the along-path samples (``exact``, the reference;
    ``local``, :class:`palpate.gp.LocalGP`; ``auto``, :func:`palpate.gp.make_model`'s
    choice by the expected number of samples); ``filter_window``: the simulated probe's
    moving average, samples at 300 Hz (1: none); ``lag``: the correction of the
    ``+lag`` rows, seconds (None: the filter's own, :func:`palpate.probe.lag.filter_lag`).
    """

    trials: int = 5
    seed: int = 0
    grid: int = protocol.GRID
    noise: float = protocol.NOISE
    position_error: float = protocol.POSITION_ERROR
    speed: float = protocol.SPEED
    spacing: float = protocol.SPACING
    raster_spacing: float = protocol.RASTER_SPACING
    row_spacing: float = protocol.ROW_SPACING
    depth: float = protocol.DEPTH
    width: float = protocol.WIDTH
    height: float = protocol.HEIGHT
    iterations: int = protocol.ITERATIONS
    tumors: tuple[str, ...] = ("disk", "horseshoe")
    model: str = "exact"
    filter_window: int = protocol.FILTER_WINDOW
    lag: float | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.trials, int) and self.trials >= 1):
            raise click.BadParameter(f"trials must be >= 1; got {self.trials!r}")
        if self.model not in ("exact", "local", "auto"):
            raise click.BadParameter(f"model must be exact, local or auto; got {self.model!r}")
        if not (isinstance(self.filter_window, int) and self.filter_window >= 1):
            raise click.BadParameter(f"filter_window must be an integer >= 1; got {self.filter_window!r}")
        if self.lag is not None and not (math.isfinite(self.lag) and self.lag >= 0):
            raise click.BadParameter(f"lag must be >= 0 seconds; got {self.lag!r}")

    @property
    def correction(self) -> float:
        """The lag correction of the ``+lag`` rows, seconds."""
        return filter_lag(self.filter_window) if self.lag is None else float(self.lag)

    def run_spec(self, tumor: str, *, protocol: str, spacing: float, probe_seed: int, session_seed: int = 0,
                 path: str = "points", lag: float = 0.0, level: str = "implicit", gamma: float = protocol.GAMMA) -> RunSpec:
        """The :class:`~palpate.runs.spec.RunSpec` of one row of the table."""
        return RunSpec(
            protocol=protocol,  # type: ignore[arg-type]
            session=physical_session_config(iterations=self.iterations, noise=self.noise, seed=session_seed, path=path,
                                            level=level, gamma=gamma),
            width=self.width,
            height=self.height,
            nx=self.grid,
            ny=self.grid,
            tissue=TissueSpec(shape=tumor, noise=self.noise),
            robot=RobotSpec(position_error=self.position_error, seed=self.seed),
            probe=ProbeSpec(seed=probe_seed, filter_window=self.filter_window, lag=lag),
            depth=self.depth,
            speed=self.speed,
            spacing=spacing,
            row_spacing=self.row_spacing,
            gp=self.model,  # type: ignore[arg-type]
        )


@dataclass
class MethodResult:
    """One method on one phantom (lists over trials); ``curves`` per trial the
    ``(robot time s, error %)`` points after each batch (or raster fraction)."""

    method: str
    tumor: str
    errors: list[float] = field(default_factory=list)
    measurements: list[int] = field(default_factory=list)
    selected: list[int] = field(default_factory=list)
    path_m: list[float] = field(default_factory=list)
    time_s: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    curves: list[list[tuple[float, float]]] = field(default_factory=list)

    def mean(self, name: str) -> float:
        return float(np.mean(getattr(self, name)))

    def std(self, name: str) -> float:
        v = getattr(self, name)
        return float(np.std(v, ddof=1)) if len(v) > 1 else 0.0


def _run(spec: RunSpec) -> tuple[RunOutcome, Shape]:
    """One run of ``spec`` through the runner on a fresh simulated setup (robot, tilted
    phantom, registration from four corner contacts), on the registered region."""
    robot, probe, shape = open_world(spec)
    if shape is None:
        raise ConfigError("table 3.2 needs a simulated tissue with a known tumor")
    with robot:
        out = drive(spec, robot, probe, region="registered")
    return out, shape


def _raster_error(uv: np.ndarray, v: np.ndarray, ws: Any, shape: Shape) -> float:
    mu = delaunay_map(uv, v, ws)
    return float(evaluate(map_region(mu, ws, protocol.ALPHA), shape, ws).error_percent)


def _raster(cfg: Table32Config, tumor: str, spacing: float, name: str, *, corrected: str | None = None) -> list[MethodResult]:
    """The raster row ``name`` (and, with ``corrected``, a row of that name from the same
    samples placed at their lag-corrected positions)."""
    res = MethodResult(name, tumor)
    t0 = time.perf_counter()
    out, shape = _run(cfg.run_spec(tumor, protocol="raster", spacing=spacing, probe_seed=cfg.seed))
    ws = out.controller.workspace
    uv = np.array([s.uv for s in out.samples])
    v = np.array([s.value for s in out.samples])
    t = np.array([s.t for s in out.samples])
    rows = [(res, uv)]
    if corrected is not None:
        rows.append((MethodResult(corrected, tumor), place_at_filter_centre(t, uv, cfg.correction)))
    for r, pos in rows:
        r.errors.append(_raster_error(pos, v, ws, shape))
        r.measurements.append(len(out.samples))
        r.selected.append(len(out.samples))
        r.path_m.append(out.controller.path_length)
        r.time_s.append(out.elapsed)
        cut = [int(round(f * len(v))) for f in (0.2, 0.4, 0.6, 0.8)]
        curve = [(float(t[c - 1] - t[0]) * out.elapsed / max(float(t[-1] - t[0]), 1e-9), _raster_error(pos[:c], v[:c], ws, shape))
                 for c in cut]
        r.curves.append([*curve, (out.elapsed, r.errors[-1])])
        r.wall_s.append(time.perf_counter() - t0)
    return [r for r, _ in rows]


def _adaptive(cfg: Table32Config, tumor: str, name: str, *, path: str, lag: float, level: str = "implicit",
              gamma: float = protocol.GAMMA, on_trial: Callable[[], None] | None = None) -> MethodResult:
    res = MethodResult(name, tumor)
    for trial in range(cfg.trials):
        t0 = time.perf_counter()
        spec = cfg.run_spec(tumor, protocol="adaptive", spacing=cfg.spacing, probe_seed=cfg.seed * 1000 + trial + 1,
                            session_seed=cfg.seed * 1000 + trial, path=path, lag=lag, level=level, gamma=gamma)
        curve: list[tuple[float, float]] = []
        robot, probe, shape = open_world(spec)
        if shape is None:
            raise ConfigError("table 3.2 needs a simulated tissue with a known tumor")

        def batch_done(sess: Any, elapsed: float, _shape: Shape = shape, _curve: list[tuple[float, float]] = curve) -> None:
            with contextlib.suppress(PalpateError):
                _curve.append((float(elapsed), float(sess.metrics(_shape).error_percent)))

        with robot:
            out = drive(spec, robot, probe, region="registered", on_batch=batch_done)
        sc = spec.session
        if out.session is None:
            raise ConfigError("an adaptive run returned no session")
        res.time_s.append(out.elapsed)
        res.errors.append(out.session.metrics(shape).error_percent)
        res.measurements.append(len(out.samples))
        res.selected.append(sc.n_initial + sc.iterations * sc.batch_size)
        res.path_m.append(out.controller.path_length)
        res.curves.append(curve)
        res.wall_s.append(time.perf_counter() - t0)
        if on_trial is not None:
            on_trial()
    return res


#: The rows of the table, in order.
METHODS = ("raster", "raster 1/mm", "raster +lag", "ils-ucb", "travel+lag", "travel+plateau")


def run_table32(cfg: Table32Config | None = None, *, echo: Any = None, on_run: Callable[[str], None] | None = None) -> dict[str, list[MethodResult]]:
    """Run the protocol for each phantom; returns {tumor: rows in :data:`METHODS` order}:
    raster, raster 1/mm, raster +lag, ILS-UCB (the thesis's rule), travel+lag (the thesis's
    level) and travel+plateau (the data-driven level). ``on_run(method)`` is called after
    each run (two rasters and ``cfg.trials`` trials of each adaptive rule per phantom)."""
    cfg = cfg or Table32Config()
    out: dict[str, list[MethodResult]] = {}
    tick = on_run or (lambda _name: None)
    for tumor in cfg.tumors:
        rows = [*_raster(cfg, tumor, cfg.raster_spacing, "raster", corrected="raster +lag")]
        tick("raster")
        rows += _raster(cfg, tumor, 1e-3, "raster 1/mm")
        tick("raster 1/mm")
        rows.append(_adaptive(cfg, tumor, "ils-ucb", path="points", lag=0.0, on_trial=lambda: tick("ils-ucb")))
        rows.append(_adaptive(cfg, tumor, "travel+lag", path="travel", lag=cfg.correction,
                              on_trial=lambda: tick("travel+lag")))
        rows.append(_adaptive(cfg, tumor, "travel+plateau", path="travel", lag=cfg.correction, level=TRAVEL_LEVEL,
                              gamma=TRAVEL_GAMMA, on_trial=lambda: tick("travel+plateau")))
        by = {r.method: r for r in rows}
        out[tumor] = [by[m] for m in METHODS]
        if echo:
            echo(f"  {tumor}: done")
    return out


def claims(rows: list[MethodResult]) -> dict[str, bool]:
    """The claims one phantom's rows are checked against (names say what they compare)."""
    by = {r.method: r for r in rows}
    raster, ils, lagged, travel = by["raster"], by["ils-ucb"], by["travel+lag"], by["travel+plateau"]
    return {
        "ILS-UCB error no worse than raster": ils.mean("errors") <= raster.mean("errors"),
        "ILS-UCB >= 10x fewer selected points than raster measurements": raster.mean("measurements") >= 10 * ils.mean("selected"),
        "ILS-UCB shorter palpation time than raster": ils.mean("time_s") < raster.mean("time_s"),
        "travel+lag shorter palpation time than ILS-UCB": lagged.mean("time_s") < ils.mean("time_s"),
        "travel+plateau error <= raster error / 2": travel.mean("errors") <= raster.mean("errors") / 2,
        "travel+plateau time <= raster time / 2": travel.mean("time_s") <= raster.mean("time_s") / 2,
        "travel+plateau error <= ILS-UCB error": travel.mean("errors") <= ils.mean("errors"),
        "travel+plateau time <= 0.7 x ILS-UCB time": travel.mean("time_s") <= 0.7 * ils.mean("time_s"),
    }


def _fmt(r: MethodResult) -> str:
    err = f"{r.mean('errors'):.2f}" + (f" +- {r.std('errors'):.2f}" if len(r.errors) > 1 else "")
    return (
        f"{r.method:<14} {r.mean('measurements'):>9.0f} {r.mean('selected'):>9.0f} {r.mean('path_m'):>8.2f} "
        f"{r.mean('time_s'):>9.0f} {err:>14}"
    )
