"""``palpate table31 | table32 | convergence | compare``: the thesis's tables and figure,
and paired comparisons of methods on the same seeds."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any

import click

from palpate.cli.main import PalpateCommand, UsageFailure
from palpate.cli.options import (
    BIAS,
    KERNELS,
    NOISE,
    Quantity,
    check_methods,
    check_session_size,
    check_trial_count,
    console,
    count_fallbacks,
    jobs_option,
    json_option,
    out_dir_option,
    seed_option,
    template_config,
    within_trials,
)
from palpate.cli.progress import tracked
from palpate.cli.sweep import scheduler_option

__all__ = ["table31", "table32", "convergence", "compare"]

_FRACTION = NOISE
_BIAS = BIAS


@click.command(cls=PalpateCommand)
@click.option("--trials", default=5, show_default=True, type=click.IntRange(min=1), callback=within_trials, help="Trials per cell.")
@jobs_option()
@seed_option("Base seed (the trial seeds derive from it; an integer >= 0).")
@out_dir_option("table31.md and table31.csv")
@click.option("--lengthscale", default=2.5, show_default=True, type=Quantity("mm", min=0, min_open=True),
              help="GP lengthscale, mm (of methods that do not set their own).")
@click.option("--kernel", default="matern32", show_default=True, type=click.Choice(KERNELS),
              help="GP kernel (of methods that do not set their own).")
@click.option("--method", "-m", "methods", multiple=True,
              help="Methods to run side by side (repeat the option): evr, ucb, ils-ucb (the default three), "
                   "a preset of palpate.gpas.methods, or any acquisition or schedule. "
                   "With two or more, paired per-seed differences against the first are printed.")
@click.option("--tumor", "tumors", multiple=True,
              help="Tumors (repeat): disk, horseshoe (default both) or ellipse, rectangle, cross, kidney, small-edge, two-disks.")
@click.option("--rows", "row_sel", default="all", show_default=True,
              help="Rows: all, noise, bias, or comma-separated labels such as 'noise 1%,noise 10%'.")
@scheduler_option
@click.option("--results", "results_path", default=None, type=click.Path(dir_okay=False, path_type=Path),
              help="Stream every finished trial to this JSON-lines file and skip the trials already in it (resume).")
def table31(trials: int, jobs: int, seed: int, out_dir: Path, lengthscale: float, kernel: str,
            methods: tuple[str, ...], tumors: tuple[str, ...], row_sel: str,
            scheduler: str | None, results_path: Path | None) -> None:
    """Reproduce the thesis's Table 3.1 (48 cells) beside its published numbers.

    With --method, runs any methods on the same seeds (common random numbers), so the
    thesis's ILS-UCB and the methods beyond it appear side by side. With --scheduler,
    the trials run on a Dask cluster; with --results, an interrupted run resumes.
    """
    from palpate.experiments.protocols import ALGORITHMS, TUMORS
    from palpate.experiments.table31 import run_table31

    con = console()
    ms = check_methods(tuple(methods) or ALGORITHMS)
    tus = tuple(tumors) or TUMORS
    rows = _select_rows(row_sel)
    n = len(rows) * len(tus) * len(ms) * trials
    check_trial_count(n)
    with _tracked(con, f"Table 3.1 ({jobs} workers)", n) as (fallbacks, done):
        table = run_table31(trials=trials, seed=seed, jobs=jobs, rows=rows, tumors=tus, methods=ms,
                            template=template_config(lengthscale_mm=lengthscale, kernel=kernel),
                            on_result=done, scheduler=scheduler, results_path=results_path)
    _print_table31(con, table)
    md, csv_path = table.write(out_dir)
    if len(ms) >= 2:
        _print_paired(con, table, out_dir)
    _print_fallbacks(con, fallbacks)
    con.print(f"wrote {md} and {csv_path} ({table.seconds:.1f} s, seed {seed})")


@contextmanager
def _tracked(con: Any, label: str, total: int) -> Iterator[tuple[Any, Callable[[int, Any], None]]]:
    """A progress bar over ``total`` trials and the level-fit fallbacks they report:
    yields ``(fallbacks, on_result)``, ``on_result(i, result)`` for each finished trial."""
    with count_fallbacks() as fallbacks, tracked(label, total, unit="trials") as bar:

        def done(i: int, r: Any) -> None:
            fallbacks.add_result(r)
            bar.advance()

        yield fallbacks, done


def _print_fallbacks(con: Any, fallbacks: Any) -> None:
    line = fallbacks.summary()
    if line:
        con.print(line)


def _select_rows(sel: str) -> tuple[Any, ...]:
    from palpate.errors import ConfigError
    from palpate.experiments.protocols import TABLE31_ROWS

    if sel == "all":
        return TABLE31_ROWS
    if sel in ("noise", "bias"):
        return tuple(r for r in TABLE31_ROWS if r.factor == sel)
    wanted = [w.strip() for w in sel.split(",") if w.strip()]
    labels = {r.label: r for r in TABLE31_ROWS}
    bad = [w for w in wanted if w not in labels]
    if bad or not wanted:
        raise ConfigError(f"--rows: unknown row(s) {bad or sel!r}; expected all, noise, bias or labels among {', '.join(labels)}")
    return tuple(labels[w] for w in wanted)


def _print_paired(con: Any, table: Any, out_dir: Path, rows: Any = None) -> None:
    """Print and write (``paired.md``) the paired differences against the first method;
    ``rows`` when they are already computed (a comparison's)."""
    from rich.table import Table

    from palpate.experiments.compare import compare_table, paired_markdown

    base = table.methods[0]
    rows = compare_table(table, baseline=base) if rows is None else rows
    t = Table(title=f"paired per-seed differences against {base} ({table.trials} trials per cell, seed {table.seed})")
    for c in ("row", "tumor", "method", "mean", f"{base} mean", "mean diff ± s.e.", "wins"):
        t.add_column(c, justify="right" if c not in ("row", "tumor", "method") else "left")
    for p in rows:
        t.add_row(p.row, p.tumor, p.method, f"{p.mean_method:.3f}", f"{p.mean_baseline:.3f}",
                  f"{p.mean_diff:+.3f} ± {p.stderr_diff:.3f}", f"{p.wins}/{p.n}")
    con.print(t)
    path = Path(out_dir) / "paired.md"
    path.write_text(f"Paired per-seed differences against {base}, seed {table.seed}.\n\n" + paired_markdown(rows))
    con.print(f"wrote {path}")


@click.command(cls=PalpateCommand)
@click.option("--method", "-m", "methods", multiple=True, required=True,
              help="Methods to compare (repeat; the first is the baseline), e.g. -m ils-ucb -m evr.")
@click.option("--tumor", "tumors", multiple=True,
              help="Tumors (repeat): a named phantom (palpate.tissue.phantoms) or a file in the thesis's 50 x 25 mm "
                   "workspace: WKT (.wkt), GeoJSON (.json/.geojson) in --units, or a top-view mask image (.png); "
                   "default disk and horseshoe.")
@click.option("--units", default="mm", show_default=True, type=click.Choice(["mm", "cm", "m"]),
              help="Length unit of a WKT or GeoJSON tumor file.")
@click.option("--noise", "noises", multiple=True, type=_FRACTION,
              help="Noise levels, fractions of the stiffness range (repeat); default 0.01 and 0.10.")
@click.option("--bias", "biases", multiple=True, type=_BIAS,
              help="Bias levels, fractions of the stiffness range (repeat), simulated without noise.")
@click.option("--trials", default=10, show_default=True, type=click.IntRange(min=1), callback=within_trials, help="Trials per cell.")
@jobs_option()
@seed_option("Base seed (the trial seeds derive from it; an integer >= 0).")
@out_dir_option("compare.md, compare.csv and paired.md")
def compare(methods: tuple[str, ...], tumors: tuple[str, ...], units: str, noises: tuple[float, ...],
            biases: tuple[float, ...], trials: int, jobs: int, seed: int, out_dir: Path) -> None:
    """Run several methods on the same seeds and print paired per-seed differences."""
    from palpate.experiments.compare import compare_rows, run_compare
    from palpate.experiments.trial import thesis_tumor

    con = console()
    if len(methods) < 2:
        raise UsageFailure(f"--method: compare needs at least two methods (the first is the baseline); got {list(methods)}")
    ms = check_methods(methods)
    rows = compare_rows(noises, biases)
    tus = tuple(_tumor_key(t, units) for t in tumors) or ("disk", "horseshoe")
    for t in tus:
        thesis_tumor(t)  # a bad name or file fails here, in one line, before any trial runs
    n = len(rows) * len(tus) * len(ms) * trials
    check_trial_count(n)
    with _tracked(con, f"compare ({jobs} workers)", n) as (fallbacks, done):
        comparison = run_compare(ms, rows=rows, tumors=tus, trials=trials, seed=seed, jobs=jobs, on_result=done)
    _print_table31(con, comparison.table, title="Method comparison", thesis=False)
    md, csv_path = comparison.write(out_dir)
    _print_paired(con, comparison.table, out_dir, comparison.paired)
    _print_fallbacks(con, fallbacks)
    con.print(f"wrote {md} and {csv_path} ({comparison.table.seconds:.1f} s, seed {seed})")


def _tumor_key(tumor: str, units: str) -> str:
    """A trial's tumor: a phantom name as is, a WKT/GeoJSON file with its unit (``path#cm``)."""
    if tumor.lower().endswith((".wkt", ".json", ".geojson")) and units != "mm":
        return f"{tumor}#{units}"
    return tumor


def _print_table31(con: Any, table: Any, *, title: str = "Table 3.1", thesis: bool = True) -> None:
    from rich.table import Table

    from palpate.experiments.protocols import TABLE31_THESIS

    t = Table(title=f"{title}: error, % of search area — palpate mean ± s.e. over {table.trials} trials"
                    + (" (thesis)" if thesis else ""))
    t.add_column("row")
    for tu in table.tumors:
        for m in table.methods:
            t.add_column(f"{tu}\n{m}", justify="right")
    for row in table.rows:
        cells = [row.label]
        for tu in table.tumors:
            means = {m: table.mean(row.label, tu, m) for m in table.methods}
            best = min(means, key=lambda k: means[k])
            for m in table.methods:
                th = TABLE31_THESIS.get(row.label, {}).get(tu, {}).get(m) if thesis else None
                s = f"{means[m]:.3f} ± {table.stderr(row.label, tu, m):.3f}" + (f"\n({th:.3f})" if th is not None else "")
                cells.append(f"[bold]{s}[/bold]" if m == best else s)
        t.add_row(*cells)
    con.print(t)
    if "ils-ucb" in table.methods:
        wins, pairs = table.best_counts("ils-ucb")
        con.print(f"ILS-UCB has the lowest error in {wins} of {pairs} (row, tumor) pairs.")


@click.command(cls=PalpateCommand)
@click.option("--trials", default=5, show_default=True, type=click.IntRange(min=1), callback=within_trials, help="Trials per noise level and algorithm.")
@jobs_option()
@seed_option("Base seed (the trial seeds derive from it; an integer >= 0).")
@click.option("--noise", "noises", multiple=True, type=_FRACTION, default=(0.01, 0.10), show_default=True,
              help="Noise levels, fractions of the stiffness range (repeat; one panel each).")
@click.option("--tumor", default="horseshoe", show_default=True, type=click.Choice(["disk", "horseshoe"]), help="The thesis tumor.")
@out_dir_option("convergence.png and convergence.csv")
def convergence(trials: int, jobs: int, seed: int, noises: tuple[float, ...], tumor: str, out_dir: Path) -> None:
    """Reproduce Figure 3.3: error against iteration for the three algorithms."""
    from palpate.experiments.convergence import run_convergence

    con = console()
    with _tracked(con, "Figure 3.3", len(noises) * 3 * trials) as (fallbacks, done):
        res = run_convergence(trials=trials, jobs=jobs, seed=seed, noises=noises, tumor=tumor, on_result=done)
        fig, csv_path = res.write(out_dir)
    for noise, curves in res.curves.items():
        finals = ", ".join(f"{m} {sum(c[-1] for c in v) / len(v):.3f} %" for m, v in curves.items())
        con.print(f"noise {noise * 100:g} %: final error {finals}")
    _print_fallbacks(con, fallbacks)
    con.print(f"wrote {fig} and {csv_path} (seed {seed})")


@click.command("table32", cls=PalpateCommand)
@click.option("--trials", type=click.IntRange(min=1), callback=within_trials, default=5, show_default=True, help="Adaptive trials per phantom and method.")
@seed_option("Seed of the probe noise and the robot's positioning error (an integer >= 0).")
@click.option("--grid", type=click.IntRange(min=2), default=100, show_default=True, help="Candidate grid points per axis.")
@click.option("--noise", type=_FRACTION, default=0.05, show_default=True, help="Probe noise, a fraction of the stiffness range.")
@click.option("--position-error-mm", type=Quantity("mm", min=0), default=1.0, show_default=True,
              help="The simulated robot's RMS positioning error, mm.")
@click.option("--iterations", type=click.IntRange(min=0), default=20, show_default=True, help="Adaptive batches after the initial design.")
@click.option("--model", type=click.Choice(["exact", "local", "auto"]), default="exact", show_default=True,
              help="GP fusing the along-path samples: the exact reference, LocalGP, or chosen by size.")
@click.option("--probe-filter", type=click.IntRange(min=1), default=50, show_default=True,
              help="The simulated probe's moving average, samples at 300 Hz (1: no filter, no lag).")
@click.option("--lag", "lag_ms", type=Quantity("ms", min=0), default=None,
              help="Lag correction of the +lag rows, ms (default: the filter's, (window - 1) / 600 Hz = 81.7 ms).")
@click.option("--figure", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Draw error against robot time for each method to this PNG.")
@json_option("Print the results as one JSON object instead of the table.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the results as JSON to this file.")
def table32(trials: int, seed: int, grid: int, noise: float, position_error_mm: float, iterations: int, model: str,
            probe_filter: int, lag_ms: float | None, figure: Path | None, as_json: bool, output: Path | None) -> None:
    """Thesis Table 3.2 (physical protocol) on the simulated dVRK: the raster, ILS-UCB with
    the thesis's batch rule, and travel-aware batches with lag correction (at the thesis's
    level and at the data-driven plateau level)."""
    from palpate.experiments.table32 import THESIS_TABLE32, Table32Config, claims, run_table32
    from palpate.experiments.table32 import _fmt as fmt

    cfg = Table32Config(trials=trials, seed=seed, grid=grid, noise=noise, position_error=position_error_mm * 1e-3,
                        iterations=iterations, model=model, filter_window=probe_filter,
                        lag=None if lag_ms is None else lag_ms * 1e-3)
    from palpate.runs.protocol import physical_session_config

    sc = physical_session_config(noise=noise, seed=seed)
    check_session_size(n_grid=grid * grid, grid_text=f"--grid {grid}", n_initial=sc.n_initial, batch_size=sc.batch_size,
                       iterations=iterations, budget=None, sliding=True, width_m=cfg.width, height_m=cfg.height,
                       spacing_m=1e-3)
    echo = (lambda *a, **k: None) if as_json else click.echo
    echo(
        f"Table 3.2, simulated dVRK: 5.4 x 4.9 cm, alpha 0.7, 5 mm/s, probe noise {noise:.0%}, "
        f"positioning error {position_error_mm:g} mm, probe filter {probe_filter} samples at 300 Hz, lag correction "
        f"{cfg.correction * 1e3:.1f} ms, grid {grid}x{grid}, seed {seed}, {trials} adaptive trials"
    )
    n = len(cfg.tumors) * (2 + 3 * cfg.trials)
    with tracked("Table 3.2", n, quiet=as_json, unit="runs") as bar:
        res = run_table32(cfg, echo=None if as_json else click.echo, on_run=lambda _name: bar.advance())
    ok = True
    for tumor, rows in res.items():
        th = THESIS_TABLE32[tumor]
        echo(f"\n{tumor} (error % of {cfg.width * cfg.height * 1e4:.2f} cm^2)")
        echo(f"{'method':<14} {'measured':>9} {'selected':>9} {'path m':>8} {'time s':>9} {'error %':>14}   thesis")
        notes = {"raster": f"{th['raster']:.2f} ({th['raster_n']} measurements)",
                 "ils-ucb": f"{th['ils_mean']:.2f} +- {th['ils_std']:.2f} (200 selected points)"}
        for r in rows:
            echo(fmt(r) + f"   {notes.get(r.method, '-')}")
        for r in rows:
            if len(r.errors) > 1:
                echo(f"  {r.method} trials: " + ", ".join(f"{e:.2f}" for e in r.errors))
        for k, v in claims(rows).items():
            echo(f"  [{'ok' if v else 'FAIL'}] {k}")
            ok &= v
    if figure is not None:
        from palpate.plots import plot_error_time

        plot_error_time({t: {r.method: r.curves for r in rows if r.method != "raster 1/mm"} for t, rows in res.items()}, figure)
        echo(f"wrote {figure}")
    doc = {"config": asdict(cfg), "results": {t: [asdict(r) for r in rows] for t, rows in res.items()},
           "thesis": THESIS_TABLE32, "claims": {t: claims(rows) for t, rows in res.items()}, "claims_hold": ok}
    if output is not None:
        output.write_text(json.dumps(doc, indent=2))
    if as_json:
        click.echo(json.dumps(doc, indent=2))
        return
    echo("\nall claims hold" if ok else "\nsome claims do not hold")
