"""``palpate sweep CONFIG``: any list or grid of trials, locally or on a Dask cluster."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click

from palpate.cli.main import PalpateCommand
from palpate.cli.options import check_session_size, console, jobs_option, out_dir_option

__all__ = ["sweep", "scheduler_option", "results_option"]


def scheduler_option(f: Any) -> Any:
    """The ``--scheduler tcp://HOST:PORT`` option shared by the sweep commands."""
    return click.option(
        "--scheduler", default=None, metavar="tcp://HOST:PORT",
        help="Run trials on this Dask distributed scheduler (pip install 'palpate[cluster]'); default: local processes.",
    )(f)


def results_option(default_name: str) -> Any:
    """The ``--results FILE.jsonl`` option: stream results there and resume from it."""
    return click.option(
        "--results", "results_path", default=None, type=click.Path(dir_okay=False, path_type=Path),
        help=f"JSON-lines file the results stream to as trials finish; trials already in it are not run again "
        f"(default: OUT/{default_name}).",
    )


@click.command(cls=PalpateCommand)
@click.argument("config", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@jobs_option("Local worker processes (ignored with --scheduler).")
@scheduler_option
@results_option("sweep.jsonl")
@out_dir_option("the results file (sweep.jsonl)")
def sweep(config: Path, jobs: int, scheduler: str | None, results_path: Path | None, out_dir: Path) -> None:
    """Run the trials of CONFIG (JSON or TOML: a list of trials, or base + grid + repeats).

    Prints the mean boundary error (% of the search area) +- standard error of every
    combination, with the seeds, and streams every trial to the results file.
    """
    from palpate.experiments.cluster import load_sweep_config, run_sweep
    from palpate.geometry import thesis_workspace

    con = console()
    specs = load_sweep_config(config)
    ws = thesis_workspace()
    for sc in {(s.config.n_initial, s.config.batch_size, s.config.iterations, s.config.stop.budget) for s in specs}:
        check_session_size(n_grid=ws.nx * ws.ny, grid_text=f"a {ws.nx} x {ws.ny} grid", n_initial=sc[0],
                           batch_size=sc[1], iterations=sc[2], budget=sc[3], sliding=False,
                           names={"--batch-size": "config.batch_size", "--n-initial": "config.n_initial",
                                  "--iterations": "config.iterations"})
    path = results_path or out_dir / "sweep.jsonl"
    from palpate.cli.progress import tracked

    with tracked("sweep", len(specs), unit="trials") as bar:
        results = run_sweep(specs, jobs=jobs, scheduler=scheduler, results_path=path, on_result=bar.done)
    varying = _varying_fields([r.spec for r in results])
    groups: dict[tuple[Any, ...], list[Any]] = {}
    for r in results:
        groups.setdefault(tuple(_fmt(r.spec.settings()[k]) for k in varying), []).append(r)
    head = " | ".join(varying) if varying else "all trials"
    con.print(f"| {head} | n | error % (mean ± s.e.) | seeds |")
    for key, rs in groups.items():
        errs = [r.error_percent for r in rs]
        mean = sum(errs) / len(errs)
        se = math.sqrt(sum((e - mean) ** 2 for e in errs) / (len(errs) - 1) / len(errs)) if len(errs) > 1 else 0.0
        seeds = ",".join(str(r.spec.seed) for r in rs)
        con.print(f"| {' | '.join(key) if key else '-'} | {len(rs)} | {mean:.3f} ± {se:.3f} | {seeds} |")
    con.print(f"{len(results)} trials; results in {path}")


def _varying_fields(specs: list[Any]) -> list[str]:
    if not specs:
        return []
    names = list(specs[0].settings())
    return [n for n in names if len({_fmt(s.settings()[n]) for s in specs}) > 1]


def _fmt(v: Any) -> str:
    return repr(v) if not isinstance(v, str) else v
