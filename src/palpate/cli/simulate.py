"""``palpate demo`` and ``palpate simulate``: one simulated palpation session, reported."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import click

from palpate.cli.main import PalpateCommand
from palpate.cli.options import (
    DEFAULT_METHOD,
    check_session_size,
    confidence_defaults,
    console,
    count_fallbacks,
    figure_option,
    json_option,
    limit_blas,
    method_session_config,
    out_dir_option,
    plot_extra_missing,
    protocol_config,
    seed_option,
    session_options,
    trial_spec,
    tumor_options,
)

__all__ = ["demo", "simulate", "resolve_tumor"]


@click.command(cls=PalpateCommand)
@out_dir_option("the figure (demo.png)")
@seed_option()
@json_option()
@click.option("--method", "-m", default=DEFAULT_METHOD, show_default=True,
              help="A named method (adaptive, the default; ils-ucb, the thesis's; evr, ucb or a preset of "
                   "palpate.gpas.methods).")
def demo(out_dir: Path, seed: int, as_json: bool, method: str) -> None:
    """One simulated session on the thesis's horseshoe (1 % noise), the adaptive method by default.

    Prints the boundary error after every iteration, the confident inside/outside sets
    and their margin, and writes a figure of the stiffness mean with the samples, the
    estimated, confident and true boundaries, and the sigma map.
    """
    no_plot = plot_extra_missing()
    _run_and_report(
        tumor_arg="horseshoe", width_mm=None, height_mm=None, units="mm", method=method, algorithm=None, noise=0.01, bias=0.0,
        seed=seed, iterations=10, batch_size=10, n_initial=5, gamma=0.5, alpha=0.5, lengthscale=None, kernel=None,
        figure=None if no_plot else out_dir / "demo.png", as_json=as_json, title="palpate demo",
    )
    if no_plot:
        click.echo(f"no figure drawn: it needs the [plot] extra ({no_plot}): pip install 'palpate[plot]'", err=True)


@click.command(cls=PalpateCommand)
@tumor_options()
@session_options()
@figure_option()
@json_option()
def simulate(tumor: str, width_mm: float | None, height_mm: float | None, units: str, figure: Path | None,
             as_json: bool, **kw: Any) -> None:
    """One simulated palpation session of a named or drawn tumor, reported after every batch.

    The tissue is the thesis's sigmoid stiffness model (eq. 3.4) with the given noise and bias.
    """
    _run_and_report(tumor_arg=tumor, width_mm=width_mm, height_mm=height_mm, units=units, figure=figure,
                    as_json=as_json, title="palpate simulate", **kw)


def _run_and_report(
    *,
    tumor_arg: str,
    width_mm: float | None,
    height_mm: float | None,
    units: str,
    method: str | None = None,
    algorithm: str | None,
    level_rule: str | None = None,
    known_level: float | None = None,
    bias_aware: bool | None = None,
    delta: float = 0.05,
    stop_mm2: float | None = None,
    budget: int | None = None,
    noise: float,
    bias: float,
    seed: int,
    iterations: int,
    batch_size: int,
    n_initial: int,
    gamma: float,
    alpha: float,
    lengthscale: float | None,
    kernel: str | None,
    overrides: tuple[str, ...] = (),
    figure: Path | None,
    as_json: bool,
    title: str,
) -> None:
    from palpate.cli.progress import tracked
    from palpate.experiments.trial import simulate
    from palpate.gpas import Session

    limit_blas()
    con = console()
    workspace, shape = resolve_tumor(tumor_arg, width_mm, height_mm, units)
    base = protocol_config(gamma=gamma, alpha=alpha, iterations=iterations, batch_size=batch_size, n_initial=n_initial)
    config = method_session_config(method=method, algorithm=algorithm, level_rule=level_rule, known_level=known_level,
                                   bias_aware=bias_aware, stop_mm2=stop_mm2, budget=budget, lengthscale=lengthscale,
                                   kernel=kernel, base=base, overrides=overrides)
    spec = trial_spec(tumor=shape.name, noise=noise, bias=bias, seed=seed, config=config, method=method)
    config = spec.config
    check_session_size(n_grid=len(workspace.grid), grid_text=f"a {workspace.nx} x {workspace.ny} grid",
                       n_initial=config.n_initial, batch_size=config.batch_size, iterations=config.iterations,
                       budget=config.stop.budget, sliding=False)
    algorithm = config.algorithm
    confidence = confidence_defaults(method)
    history: list[dict[str, Any]] = []
    if not as_json:
        con.print(
            f"[bold]{title}[/bold]: {shape.name} tumor ({shape.area * 1e4:.2f} cm²) in a "
            f"{workspace.width * 1e3:g} x {workspace.height * 1e3:g} mm region, {method or algorithm} "
            f"({algorithm}, level {config.level.rule}{', bias-aware' if config.model.trend else ''}), "
            f"noise {noise * 100:g} %, bias {bias * 100:g} %, seed {seed}"
        )
    # The coverage rule may add batches after the iterations; the bar ends where the run did.
    with tracked("palpating", iterations + 1 + config.coverage.extra_batches, quiet=as_json, console=con) as bar:

        def report(s: Session, m: Any) -> None:
            err = m.error_percent if m is not None else float("nan")
            history.append({"iteration": s.iteration - 1, "n_measurements": s.n_measurements, "error_percent": err,
                            "path_length_mm": s.path_length * 1e3})
            if not as_json:
                bar.print(
                    f"  iteration {s.iteration - 1:2d}: {s.n_measurements:4d} measurements, "
                    f"boundary error {err:7.3f} % of the search area, path {s.path_length * 1e3:7.1f} mm"
                )
            bar.advance()

        with count_fallbacks() as caught:
            sim = simulate(spec, workspace=workspace, tumor=shape, on_iteration=report)
        bar.update(total=bar.completed)
    caught.n += sim.level_fallbacks
    session = sim.session
    metrics = session.metrics(shape)
    from palpate.gpas.coverage import region_summary

    regions = region_summary(session.region())
    hidden = session.hidden_tumor_probability()
    conf = session.confident_sets(delta=delta, rng=seed, radius=confidence.radius, kernels=confidence.kernels)
    inside_ok, outside_ok, inside_excess, outside_excess = conf.check(shape)
    # Early fallbacks (too few samples on one side) are expected; report the final level's.
    n_fallbacks = caught.total()
    final = session.level_estimate()
    fallbacks = [f"the final level fell back to the implicit level: {final.fallback}"] if final.fallback and final.fit is None else []
    out: dict[str, Any] = {
        "tumor": shape.name, "method": method, "algorithm": algorithm, "level_rule": session.level_rule.name,
        "level": session.level(), "noise": noise, "bias": bias, "seed": seed,
        "n_measurements": session.n_measurements, "stopped": session.stopped, "path_length_mm": session.path_length * 1e3,
        "metrics": metrics.to_dict(), "history": history, "regions": regions.to_dict(),
        "hidden_tumor": {"probability": hidden, "min_radius_mm": config.coverage.min_radius * 1e3,
                         "bound": config.coverage.bound},
        "trend": session.trend, "kernel": session.posterior().kernel,
        "tilt": None if session.tilt is None else list(session.tilt.slope),
        "confident": {**conf.summary(), "inside_in_tumor": inside_ok, "outside_outside_tumor": outside_ok,
                      "inside_excess_mm2": inside_excess, "outside_excess_mm2": outside_excess},
        "level_fallbacks": fallbacks, "n_level_fallback_warnings": n_fallbacks,
    }
    if figure is not None:
        from palpate.plots import plot_session

        path = plot_session(session, figure, truth=shape,
                            title=f"{method or algorithm} on the {shape.name}: error {metrics.error_percent:.3f} %, "
                                  f"{regions.text()} (seed {seed})",
                            extra_regions={f"inside, 1-δ = {1 - conf.delta:g}": conf.inside,
                                           f"outside, 1-δ = {1 - conf.delta:g}": conf.outside,
                                           **({"unknown (unexplored)": conf.unknown} if conf.unknown is not None
                                              and not conf.unknown.is_empty else {})})
        out["figure"] = str(path)
    if as_json:
        click.echo(json.dumps(out, indent=2, default=_json_default))
        return
    con.print(
        f"[bold green]boundary error {metrics.error_percent:.3f} % of the search area[/bold green] "
        f"({metrics.error_mm2:.1f} mm²), sensitivity {metrics.sensitivity:.3f}, specificity {metrics.specificity:.4f}, "
        f"Hausdorff {metrics.hausdorff_mm:.2f} mm; {session.n_measurements} measurements, "
        f"tour length {session.path_length * 1e3:.0f} mm; seed {seed}"
    )
    bound = config.coverage.bound
    con.print(
        f"found {regions.text()}; probability of an unseen tumor of radius ≥ {config.coverage.min_radius * 1e3:g} mm "
        f"≤ {hidden:.3f}" + (f" (bound {bound:g}{'' if hidden <= bound else ', NOT met'})" if bound is not None else "")
        + f"; model: {'linear trend' if session.trend else 'no trend'}, {session.posterior().kernel} kernel"
        + (f"; level follows a drift of {session.tilt.slope[0]:+.3g} / {session.tilt.slope[1]:+.3g} across the "
           "workspace (x / y)" if session.tilt is not None else "")
    )
    if session.stopped:
        con.print(f"stopped early after {session.n_measurements} measurements: {session.stopped}")
    con.print(
        f"level h = {out['level']:.4f} ({session.level_rule.name}); confident sets at 1 - δ = {1 - conf.delta:g} "
        f"(z = {conf.z:.2f}, {conf.method}): inside {conf.inside.area * 1e6:.1f} mm², margin {conf.margin_area_mm2:.1f} mm², "
        + (f"of it unknown (unexplored) {conf.unknown.area * 1e6:.1f} mm², " if conf.unknown is not None else "") +
        f"outside {conf.outside.area * 1e6:.1f} mm², "
        f"margin width mean {conf.mean_width_mm:.2f} mm, max {conf.max_width_mm:.2f} mm; "
        f"inside set in the tumor: {'yes' if inside_ok else f'no ({inside_excess:.2f} mm² outside)'}, "
        f"outside set clear of it: {'yes' if outside_ok else f'no ({outside_excess:.2f} mm² inside)'}"
    )
    for msg in fallbacks:
        con.print(f"[yellow]warning[/yellow]: {msg}")
    if caught.summary():
        con.print(caught.summary())
    if figure is not None:
        con.print(f"figure: {out['figure']}")


def _json_default(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


def resolve_tumor(arg: str, width_mm: float | None, height_mm: float | None, units: str) -> tuple[Any, Any]:
    """Workspace and tumor Shape from a thesis name or a file (WKT, GeoJSON, mask image)."""
    from palpate.errors import ConfigError
    from palpate.geometry import Shape, Workspace
    from palpate.tissue.phantoms import PHANTOMS, phantom

    scale = {"mm": 1e-3, "m": 1.0, "cm": 1e-2}[units]
    names = tuple(PHANTOMS)
    if arg in names:
        ws = Workspace((width_mm or 50.0) * 1e-3, (height_mm or 25.0) * 1e-3)
        return ws, phantom(arg, ws)
    from palpate.geometry import mask_image_size
    from palpate.limits import read_text

    p = Path(arg)
    if not p.exists():
        raise ConfigError(f"--tumor must be one of {', '.join(names)} or an existing file (WKT, GeoJSON, PNG mask); got {arg!r}")
    suffix = p.suffix.lower()
    if suffix in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"):
        w_px, h_px = mask_image_size(p)
        long_side = 50.0
        if width_mm is None and height_mm is None:
            width_mm = long_side * w_px / max(w_px, h_px)
            height_mm = long_side * h_px / max(w_px, h_px)
        elif width_mm is None:
            assert height_mm is not None
            width_mm = height_mm * w_px / h_px
        elif height_mm is None:
            height_mm = width_mm * h_px / w_px
        ws = Workspace(width_mm * 1e-3, height_mm * 1e-3)
        return ws, Shape.from_mask_image(p, ws)
    text = read_text(p, "shape", what="tumor shape file (WKT or GeoJSON)")
    shape = Shape.from_geojson(text, name=p.stem, scale=scale) if suffix in (".json", ".geojson") else Shape.from_wkt(text, name=p.stem, scale=scale)
    if width_mm is None or height_mm is None:
        x0, y0, x1, y1 = shape.geometry.bounds
        raise ConfigError(
            f"a tumor from {p.name} needs the workspace: give --width and --height in mm "
            f"(the shape spans x {x0 * 1e3:.1f}..{x1 * 1e3:.1f} mm, y {y0 * 1e3:.1f}..{y1 * 1e3:.1f} mm; the workspace starts at 0, 0)"
        )
    ws = Workspace(width_mm * 1e-3, height_mm * 1e-3)
    return ws, shape
