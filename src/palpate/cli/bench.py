"""``palpate bench scale | sweep | speed``: benchmarks, each line a ratio against a baseline
measured in the same run."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from palpate.cli.main import PalpateGroup
from palpate.cli.options import NOISE, json_option, seed_option, within_trials

__all__ = ["bench"]

_OUTPUT_HELP = "Also write the lines as a JSON list to this file."


@click.group(cls=PalpateGroup)
def bench() -> None:
    """Benchmarks (wall-clock times: run them on a quiet machine)."""


def _report(results: list[Any], *, as_json: bool, output: Path | None, lines_printed: bool = False) -> None:
    """Print ``results`` (lines, or one JSON list) and write them to ``output``."""
    from palpate.bench.cases import as_dicts

    if as_json:
        click.echo(json.dumps(as_dicts(results), indent=2))
    elif not lines_printed:
        for r in results:
            click.echo(r.line())
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(json.dumps(as_dicts(results), indent=2))


@bench.command()
@click.option("--case", "cases", multiple=True, type=click.Choice(["raster", "live"]), default=("raster", "live"),
              show_default=True, help="Which cases to run (repeat).")
@click.option("--tumor", default="horseshoe", show_default=True, type=click.Choice(["disk", "horseshoe"]),
              help="The physical phantom's tumor.")
@click.option("--noise", default=0.01, show_default=True, type=NOISE,
              help="Noise std of the raster, a fraction of the stiffness range.")
@seed_option("Seed of the samples and the noise (an integer >= 0).")
@click.option("--live-max", default=5000, show_default=True, type=click.IntRange(600),
              help="Fused samples the live case grows to (at least 600).")
@json_option("Print the lines as one JSON list instead of text.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None, help=_OUTPUT_HELP)
def scale(cases: tuple[str, ...], tumor: str, noise: float, seed: int, live_max: int, as_json: bool,
          output: Path | None) -> None:
    """Raster mapping (11,774 samples, 40,000-point grid) and live-session asks up to 5,000 samples.

    One line per case: seconds, peak resident memory of its process, error ratio
    (scalable / exact boundary error), the exact GP's time in the same run and the ratio.
    The exact raster reference takes about a minute and 1.1 GiB.
    """
    from palpate.bench.cases import live_case, raster_case
    from palpate.cli.progress import tracked

    results = []
    with tracked("bench scale", len(set(cases)), quiet=as_json, unit="cases") as bar:
        if "raster" in cases:
            r = raster_case(tumor, noise=noise, seed=seed)
            if not as_json:
                click.echo(r.line())
            results.append(r)
            bar.advance()
        if "live" in cases:
            marks = tuple(sorted({m for m in (500, 1000, 2000, live_max) if m <= live_max}))
            for r in live_case(marks, seed=seed):
                if not as_json:
                    click.echo(r.line())
                results.append(r)
            bar.advance()
    _report(results, as_json=as_json, output=output, lines_printed=True)


@bench.command()
@click.option("--trials", default=48, show_default=True, type=click.IntRange(2), callback=within_trials, help="Table 3.1 trials per measurement.")
@seed_option("Base seed of the trials (an integer >= 0).")
@json_option("Print the lines as one JSON list instead of text.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None, help=_OUTPUT_HELP)
def sweep(trials: int, seed: int, as_json: bool, output: Path | None) -> None:
    """Sweep throughput (trials/s) on 1 and 2 local worker processes; ratio against 1."""
    from palpate.bench.cases import sweep_case
    from palpate.cli.progress import tracked

    with tracked("bench sweep", None, quiet=as_json):
        results = sweep_case(trials=trials, seed=seed)
    _report(results, as_json=as_json, output=output)



@bench.command()
@click.option("--method", "methods", multiple=True, default=("evr", "ucb", "ils-ucb", "plateau", "plateau-ils-ucb"),
              show_default=True, help="Methods whose one trial is timed (repeat).")
@click.option("--repeats", default=5, show_default=True, type=click.IntRange(1), help="Runs per trial (median).")
@click.option("--table-trials", default=5, show_default=True, type=click.IntRange(1),
              help="Table 3.1 trials per cell for the whole-table lines (5: the default table, 240 trials).")
@click.option("--no-table", is_flag=True, help="Skip the whole-table lines (1 and 2 workers).")
@click.option("--no-baseline", is_flag=True, help="Skip the scikit-learn loop (it takes several seconds).")
@click.option("--family", "family", multiple=True, metavar="METHOD",
              help="Also time the Table 3.1 of these methods (repeat) at --family-trials per cell on 2 workers, "
                   "against the default table on 2 workers.")
@click.option("--family-trials", default=10, show_default=True, type=click.IntRange(1),
              help="Trials per cell of the --family table.")
@seed_option("Seed of the timed trial (an integer >= 0).")
@json_option("Print the lines as one JSON list instead of text.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None, help=_OUTPUT_HELP)
def speed(methods: tuple[str, ...], repeats: int, table_trials: int, no_table: bool, no_baseline: bool,
          family: tuple[str, ...], family_trials: int, seed: int, as_json: bool, output: Path | None) -> None:
    """One trial of each method against the scikit-learn loop and its own floor; the whole Table 3.1 on 1 and 2 workers; `palpate --help` against `python -c pass`.

    The floor is the trial's own grid work (bytes of cached grid rows, kernel entries,
    counted while it runs) at the GEMV bandwidth and kernel cost measured in the same
    run. One BLAS thread; run it on quiet cores.
    """
    from palpate.bench.speed import as_dicts, speed_cases
    from palpate.gpas.methods import get_method

    for m in methods + family:
        get_method(m)  # an unknown method is a one-line error before anything runs
    results = []
    for r in speed_cases(methods=methods, seed=seed, repeats=repeats, table_trials=table_trials, table=not no_table,
                         baseline=not no_baseline, family=family, family_trials=family_trials):
        if not as_json:
            click.echo(r.line())
        results.append(r)
    if as_json:
        click.echo(json.dumps(as_dicts(results), indent=2))
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(json.dumps(as_dicts(results), indent=2))


@bench.command()
@click.argument("sources", nargs=-1, required=True)
@click.option("--method", "methods", multiple=True, default=("evr", "ils-ucb"), show_default=True,
              help="Method preset to replay (repeat).")
@click.option("--iterations", default=10, show_default=True, type=click.IntRange(1), help="Batches per session.")
@click.option("--batch-size", default=10, show_default=True, type=click.IntRange(1), help="Points per batch.")
@click.option("--alpha", default=0.7, show_default=True, type=click.FloatRange(0, 1, min_open=True, max_open=True),
              help="Implicit level of the boundaries.")
@click.option("--drop-rows/--no-drop-rows", default=True, show_default=True,
              help="Also measure the stability when any single row is dropped (one replay per row).")
@seed_option("Seed of the sessions and the replay noise (an integer >= 0).")
@json_option("Print the lines as one JSON list instead of text.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None, help=_OUTPUT_HELP)
def replay(sources: tuple[str, ...], methods: tuple[str, ...], iterations: int, batch_size: int, alpha: float,
           drop_rows: bool, seed: int, as_json: bool, output: Path | None) -> None:
    """Methods on recorded rasters replayed as phantoms, against the full raster's boundary.

    SOURCES: sweep CSVs, bags, example:NAME or dataset:NAME. Per recording and method:
    symmetric difference (cm²) and Hausdorff distance (mm) to the full raster's boundary,
    the largest Hausdorff move when one row is dropped (and that row), samples and path length."""
    from palpate.bench.replay import replay_recording
    from palpate.gpas.methods import method_config
    from palpate.runs.import_source import import_any

    for m in methods:
        method_config(m)  # an unknown method fails before any work
    results = []
    for src in sources:
        rec, _ = import_any(src)
        for r in replay_recording(rec, methods, alpha=alpha, iterations=iterations, batch_size=batch_size, seed=seed,
                                  drop_rows=drop_rows):
            if not as_json:
                click.echo(r.line())
            results.append(r)
    if as_json:
        click.echo(json.dumps([r.to_dict() for r in results], indent=2))
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(json.dumps([r.to_dict() for r in results], indent=2))
