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
* **ILS-UCB**: the physical protocol's adaptive session (16 initial points on a uniform
  grid, 20 batches of 10, alpha = 0.7, gamma = 0.5), sliding between the points at 5 mm/s
  with every along-path sample (1 per mm) told to the GP; ``trials`` trials differing in
  the probe's noise.

Reported per method: measurements (and selected points), path length, palpation time
(simulated clock, at 5 mm/s) and the symmetric-difference error (% of 26.46 cm^2), beside
the thesis's numbers.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import click
import numpy as np

from palpate.errors import ConfigError
from palpate.geometry import Shape
from palpate.gpas.boundary import evaluate
from palpate.runs import protocol
from palpate.runs.maps import delaunay_map, map_region
from palpate.runs.protocol import physical_session_config
from palpate.runs.runner import RunOutcome, drive, open_world
from palpate.runs.spec import ProbeSpec, RobotSpec, RunSpec, TissueSpec

__all__ = ["THESIS_TABLE32", "Table32Config", "MethodResult", "run_table32", "table32"]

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
    choice by the expected number of samples).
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

    def __post_init__(self) -> None:
        if not (isinstance(self.trials, int) and self.trials >= 1):
            raise click.BadParameter(f"trials must be >= 1; got {self.trials!r}")
        if self.model not in ("exact", "local", "auto"):
            raise click.BadParameter(f"model must be exact, local or auto; got {self.model!r}")

    def run_spec(self, tumor: str, *, protocol: str, spacing: float, probe_seed: int, session_seed: int = 0) -> RunSpec:
        """The :class:`~palpate.runs.spec.RunSpec` of one row of the table."""
        return RunSpec(
            protocol=protocol,  # type: ignore[arg-type]
            session=physical_session_config(iterations=self.iterations, noise=self.noise, seed=session_seed),
            width=self.width,
            height=self.height,
            nx=self.grid,
            ny=self.grid,
            tissue=TissueSpec(shape=tumor, noise=self.noise),
            robot=RobotSpec(position_error=self.position_error, seed=self.seed),
            probe=ProbeSpec(seed=probe_seed),
            depth=self.depth,
            speed=self.speed,
            spacing=spacing,
            row_spacing=self.row_spacing,
            gp=self.model,  # type: ignore[arg-type]
        )


@dataclass
class MethodResult:
    """One method on one phantom (lists over trials)."""

    method: str
    tumor: str
    errors: list[float] = field(default_factory=list)
    measurements: list[int] = field(default_factory=list)
    selected: list[int] = field(default_factory=list)
    path_m: list[float] = field(default_factory=list)
    time_s: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)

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


def _raster(cfg: Table32Config, tumor: str, spacing: float, name: str) -> MethodResult:
    res = MethodResult(name, tumor)
    t0 = time.perf_counter()
    out, shape = _run(cfg.run_spec(tumor, protocol="raster", spacing=spacing, probe_seed=cfg.seed))
    ws = out.controller.workspace
    uv = np.array([s.uv for s in out.samples])
    v = np.array([s.value for s in out.samples])
    mu = delaunay_map(uv, v, ws)
    m = evaluate(map_region(mu, ws, protocol.ALPHA), shape, ws)
    res.errors.append(m.error_percent)
    res.measurements.append(len(out.samples))
    res.selected.append(len(out.samples))
    res.path_m.append(out.controller.path_length)
    res.time_s.append(out.elapsed)
    res.wall_s.append(time.perf_counter() - t0)
    return res


def _ils(cfg: Table32Config, tumor: str, *, on_trial: Callable[[], None] | None = None) -> MethodResult:
    res = MethodResult("ils-ucb", tumor)
    for trial in range(cfg.trials):
        t0 = time.perf_counter()
        spec = cfg.run_spec(tumor, protocol="adaptive", spacing=cfg.spacing, probe_seed=cfg.seed * 1000 + trial + 1,
                            session_seed=cfg.seed * 1000 + trial)
        out, shape = _run(spec)
        sc = spec.session
        if out.session is None:
            raise ConfigError("an adaptive run returned no session")
        res.time_s.append(out.elapsed)
        res.errors.append(out.session.metrics(shape).error_percent)
        res.measurements.append(len(out.samples))
        res.selected.append(sc.n_initial + sc.iterations * sc.batch_size)
        res.path_m.append(out.controller.path_length)
        res.wall_s.append(time.perf_counter() - t0)
        if on_trial is not None:
            on_trial()
    return res


def run_table32(cfg: Table32Config | None = None, *, echo: Any = None, on_run: Callable[[str], None] | None = None) -> dict[str, list[MethodResult]]:
    """Run the protocol for each phantom; returns {tumor: [raster, raster 1/mm, ils-ucb]}.
    ``on_run(method)`` is called after each run (two rasters and ``cfg.trials`` ILS-UCB
    trials per phantom)."""
    cfg = cfg or Table32Config()
    out: dict[str, list[MethodResult]] = {}
    tick = on_run or (lambda _name: None)
    for tumor in cfg.tumors:
        rows = [_raster(cfg, tumor, cfg.raster_spacing, "raster")]
        tick("raster")
        rows.append(_raster(cfg, tumor, 1e-3, "raster 1/mm"))
        tick("raster 1/mm")
        rows.append(_ils(cfg, tumor, on_trial=lambda: tick("ils-ucb")))
        out[tumor] = rows
        if echo:
            echo(f"  {tumor}: done")
    return out


def _fmt(r: MethodResult) -> str:
    err = f"{r.mean('errors'):.2f}" + (f" +- {r.std('errors'):.2f}" if len(r.errors) > 1 else "")
    return (
        f"{r.method:<12} {r.mean('measurements'):>9.0f} {r.mean('selected'):>9.0f} {r.mean('path_m'):>8.2f} "
        f"{r.mean('time_s'):>9.0f} {err:>14}"
    )


@click.command("table32")
@click.option("--trials", type=int, default=5, show_default=True, help="ILS-UCB trials per phantom.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--grid", type=int, default=protocol.GRID, show_default=True, help="Candidate grid points per axis.")
@click.option("--noise", type=float, default=protocol.NOISE, show_default=True, help="Probe noise, fraction of the stiffness range.")
@click.option("--position-error-mm", type=float, default=protocol.POSITION_ERROR * 1e3, show_default=True)
@click.option("--iterations", type=int, default=protocol.ITERATIONS, show_default=True)
@click.option("--model", type=click.Choice(["exact", "local", "auto"]), default="exact", show_default=True,
              help="GP fusing the along-path samples: the exact reference, LocalGP, or chosen by size.")
@click.option("--json", "as_json", type=click.Path(dir_okay=False), default=None, help="Also write the results as JSON.")
def table32(trials: int, seed: int, grid: int, noise: float, position_error_mm: float, iterations: int, model: str, as_json: str | None) -> None:
    """Thesis Table 3.2 (physical protocol) on the simulated dVRK: raster vs ILS-UCB."""
    cfg = Table32Config(trials=trials, seed=seed, grid=grid, noise=noise, position_error=position_error_mm * 1e-3, iterations=iterations, model=model)
    click.echo(
        f"Table 3.2, simulated dVRK: {cfg.width * 1e2:.1f} x {cfg.height * 1e2:.1f} cm, alpha {protocol.ALPHA:g}, "
        f"{cfg.speed * 1e3:g} mm/s, probe noise {noise:.0%}, "
        f"positioning error {position_error_mm:g} mm, grid {grid}x{grid}, seed {seed}, {trials} ILS-UCB trials"
    )
    res = run_table32(cfg, echo=click.echo)
    ok = True
    for tumor, rows in res.items():
        th = THESIS_TABLE32[tumor]
        click.echo(f"\n{tumor} (error % of {cfg.width * cfg.height * 1e4:.2f} cm^2)")
        click.echo(f"{'method':<12} {'measured':>9} {'selected':>9} {'path m':>8} {'time s':>9} {'error %':>14}   thesis")
        raster, _, ils = rows
        click.echo(_fmt(raster) + f"   {th['raster']:.2f} ({th['raster_n']} measurements)")
        click.echo(_fmt(rows[1]) + "   -")
        click.echo(_fmt(ils) + f"   {th['ils_mean']:.2f} +- {th['ils_std']:.2f} (200 selected points)")
        click.echo("  ILS-UCB trials: " + ", ".join(f"{e:.2f}" for e in ils.errors))
        checks = {
            "error no worse than raster": ils.mean("errors") <= raster.mean("errors"),
            ">= 10x fewer selected points": raster.mean("measurements") >= 10 * ils.mean("selected"),
            "shorter palpation time": ils.mean("time_s") < raster.mean("time_s"),
        }
        for k, v in checks.items():
            click.echo(f"  [{'ok' if v else 'FAIL'}] ILS-UCB {k}")
            ok &= v
    if as_json:
        with open(as_json, "w") as f:
            json.dump({"config": {k: v for k, v in asdict(cfg).items()}, "results": {t: [asdict(r) for r in rows] for t, rows in res.items()}, "thesis": THESIS_TABLE32}, f, indent=2)
    click.echo("\nall claims hold" if ok else "\nsome claims do not hold")

