"""Option sets shared by the commands, and the one place each configuration is built.

Lengths on the command line are millimetres (speeds mm/s, areas mm² or cm² as the
option says), noise and bias fractions of the stiffness range: what an operator reads
off a ruler. A value is validated where its option is parsed (:class:`Quantity`, click's
ranges), with the option's name and unit as the user typed them, and converted to SI
only after that (:func:`mm`).

The configurations the commands build (:func:`method_session_config`,
:func:`protocol_config`, :func:`trial_spec`, :func:`run_spec`, :func:`template_config`)
are made here and nowhere else in the CLI.

Importing this module imports click only; the numeric packages are imported inside the
builders.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import click

__all__ = [
    "DEFAULT_OUT", "FIGURE_SUFFIXES", "KERNELS", "SET_EXAMPLE", "Quantity", "NOISE", "BIAS", "mm",
    "json_option", "set_option", "figure_option", "plot_extra_missing", "out_dir_option", "seed_option", "jobs_option",
    "tumor_options", "workspace_options", "noise_options", "method_options", "run_options",
    "session_options", "SESSION_OPTION_NAMES", "check_session_size", "within_trials", "check_trial_count",
    "method_session_config", "protocol_config", "trial_spec", "confidence_defaults", "run_spec", "check_methods",
    "template_config",
    "console", "limit_blas", "count_fallbacks", "FallbackCount",
]

DEFAULT_OUT = "palpate-out"
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")
KERNELS = ("se", "matern12", "matern32", "matern52")

Decorator = Callable[[Callable[..., Any]], Callable[..., Any]]

#: The ``--set`` example in the help text: a key of the session configuration, SI units.
SET_EXAMPLE = "model.lengthscale=3.5e-3"


class Quantity(click.ParamType):
    """A finite float with a unit and bounds; a bad value fails as
    ``Invalid value for '--lengthscale': must be > 0 mm; got -1``."""

    def __init__(self, unit: str = "", *, min: float | None = None, max: float | None = None,
                 min_open: bool = False, max_open: bool = False, metavar: str | None = None) -> None:
        self.unit = unit
        self.min, self.max, self.min_open, self.max_open = min, max, min_open, max_open
        self.name = metavar or (unit if unit and unit.isalpha() else "number")

    def _u(self) -> str:
        return f" {self.unit}" if self.unit else ""

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> float:
        text = str(value)
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"expected a number{(' in ' + self.unit) if self.unit else ''}; got {text!r}", param, ctx)
        if not math.isfinite(x):
            self.fail(f"must be a finite number{(' in ' + self.unit) if self.unit else ''}; got {text}", param, ctx)
        if self.min is not None and (x < self.min or (self.min_open and x == self.min)):
            self.fail(f"must be {'>' if self.min_open else '>='} {self.min:g}{self._u()}; got {text}", param, ctx)
        if self.max is not None and (x > self.max or (self.max_open and x == self.max)):
            self.fail(f"must be {'<' if self.max_open else '<='} {self.max:g}{self._u()}; got {text}", param, ctx)
        return x

    def __repr__(self) -> str:
        return f"Quantity({self.unit!r})"


#: ``--noise`` and ``--bias``: fractions of the stiffness range, within palpate.limits.MAX_RANGE_FRACTION.
NOISE = Quantity("(fraction of the stiffness range)", min=0, max=100.0, metavar="FRACTION")
BIAS = Quantity("(fraction of the stiffness range)", min=-100.0, max=100.0, metavar="FRACTION")


def mm(value_mm: float) -> float:
    """Millimetres (or mm/s) from the command line to metres (m/s), after validation."""
    return float(value_mm) * 1e-3


def _compose(*opts: Decorator) -> Decorator:
    def deco(f: Callable[..., Any]) -> Callable[..., Any]:
        for o in reversed(opts):
            f = o(f)
        return f

    return deco


# --- single options ---------------------------------------------------------------------
def json_option(help: str = "Print the result as one JSON object instead of text.") -> Decorator:
    """``--json``: always a flag."""
    return click.option("--json", "as_json", is_flag=True, help=help)


def set_option() -> Decorator:
    """``--set KEY=VALUE`` (repeat): any field of the session configuration."""
    return click.option(
        "--set", "overrides", multiple=True, metavar="KEY=VALUE",
        help=f"Set any field of the session configuration, SI units (repeat), e.g. --set {SET_EXAMPLE}; "
             "applied after the other options (palpate.gpas.config.apply_overrides).",
    )


def plot_extra_missing() -> str | None:
    """None when the ``[plot]`` extra (matplotlib) can be imported, else the one-line reason
    (checked without importing matplotlib)."""
    import importlib.util
    import sys

    if "matplotlib" in sys.modules:
        return None if sys.modules["matplotlib"] is not None else "matplotlib cannot be imported"
    try:
        found = importlib.util.find_spec("matplotlib") is not None
    except (ImportError, ValueError):
        found = False
    return None if found else "matplotlib is not installed"


def _check_figure(ctx: click.Context, param: click.Parameter, value: Path | None) -> Path | None:
    """``--figure``: its suffix, its directory and the [plot] extra, before anything runs."""
    if value is None:
        return None
    if value.suffix.lower() not in FIGURE_SUFFIXES:
        raise click.BadParameter(f"must end in {', '.join(FIGURE_SUFFIXES)}; got {str(value)!r}", ctx=ctx, param=param)
    if not value.resolve().parent.is_dir():
        raise click.BadParameter(f"the directory of {str(value)!r} does not exist (it is not created)", ctx=ctx, param=param)
    missing = plot_extra_missing()
    if missing:
        raise click.BadParameter(f"a figure needs the [plot] extra ({missing}): pip install 'palpate[plot]'",
                                 ctx=ctx, param=param)
    return value


def figure_option(help: str = "Write a figure to this file (.png, .pdf or .svg).") -> Decorator:
    """``--figure PATH``, its suffix checked before anything runs."""
    return click.option("--figure", type=click.Path(dir_okay=False, path_type=Path), default=None,
                        callback=_check_figure, help=help)


def out_dir_option(what: str) -> Decorator:
    """``--out DIR``."""
    return click.option("--out", "out_dir", default=DEFAULT_OUT, show_default=True,
                        type=click.Path(file_okay=False, path_type=Path), help=f"Directory for {what} (created if missing).")


def seed_option(help: str = "Seed of the initial design and the measurement noise (an integer >= 0).") -> Decorator:
    """``--seed N`` (an integer >= 0)."""
    return click.option("--seed", default=0, show_default=True, type=click.IntRange(min=0), help=help)


def jobs_option(help: str = "Local worker processes.") -> Decorator:
    """``--jobs N``."""
    return click.option("--jobs", default=2, show_default=True, type=click.IntRange(min=1), help=help)


# --- option sets ------------------------------------------------------------------------
def tumor_options() -> Decorator:
    """``--tumor`` (a named phantom or a shape file), ``--width``/``--height`` (mm), ``--units``."""
    return _compose(
        click.option("--tumor", default="horseshoe", show_default=True,
                     help="A named phantom: disk, horseshoe, ellipse, rectangle, cross, kidney, small-edge, two-disks "
                          "(palpate.tissue.phantoms), or a file: WKT (.wkt), GeoJSON (.json/.geojson), in --units, or a "
                          "top-view mask image (.png)."),
        workspace_options(),
        click.option("--units", default="mm", show_default=True, type=click.Choice(["mm", "cm", "m"]),
                     help="Length unit of a WKT or GeoJSON tumor file."),
    )


def workspace_options(*, width: float | None = None, height: float | None = None, aliases: bool = False) -> Decorator:
    """``--width``/``--height`` of the workspace, mm (``aliases``: also ``--width-mm``/``--height-mm``)."""
    def opt(axis: str, default: float | None) -> Decorator:
        names = [f"--{'width' if axis == 'x' else 'height'}"] + ([f"{'--width' if axis == 'x' else '--height'}-mm"] if aliases else [])
        what = "width along x" if axis == "x" else "height along y"
        dflt = f"{default:g}" if default is not None else ("50, or from the image" if axis == "x" else "25, or from the image")
        return click.option(*names, f"{'width' if axis == 'x' else 'height'}_mm", default=default,
                            type=Quantity("mm", min=0, min_open=True),
                            help=f"Workspace {what}, mm (default {dflt}).")

    return _compose(opt("x", width), opt("y", height))


def noise_options(*, noise: float = 0.01, bias: float = 0.0) -> Decorator:
    """``--noise`` and ``--bias`` of the simulated tissue (fractions of the range)."""
    return _compose(
        click.option("--noise", default=noise, show_default=True, type=NOISE,
                     help="Measurement noise std, a fraction of the stiffness range (thesis eq. 3.4)."),
        click.option("--bias", default=bias, show_default=True, type=BIAS,
                     help="Linear bias constant beta, a fraction of the stiffness range (thesis eq. 3.4)."),
    )


#: The default ``--method``: :data:`palpate.gpas.methods.DEFAULT_METHOD` (a literal here, so
#: that the command line starts without importing the numerics; a test keeps them equal).
DEFAULT_METHOD = "adaptive"


def method_options(*, gamma: float = 0.5, alpha: float = 0.5) -> Decorator:
    """A named method and the options that override its settings."""
    return _compose(
        click.option("--method", "-m", default=DEFAULT_METHOD, show_default=True,
                     help="A named method (adaptive, the default; ils-ucb, the thesis's; evr, ucb or a preset of "
                          "palpate.gpas.methods); its acquisition, lengthscale and level are the defaults of the "
                          "options below."),
        click.option("--algorithm", "-a", default=None,
                     help="Acquisition (evr, ucb, ils-ucb, misclassification, straddle, lse, lse-intersect) or a "
                          "schedule such as 'ils-ucb:3,misclassification'. Default: the method's, else ils-ucb."),
        click.option("--level", "level_rule", default=None, type=click.Choice(["implicit", "known", "plateau"]),
                     help="Level rule: the thesis's implicit level, a known level (--known-level) or the data-driven "
                          "plateau level. Default: the method's, else implicit."),
        click.option("--known-level", default=None, type=Quantity(metavar="LEVEL"),
                     help="The level for --level known, in measurement units."),
        click.option("--bias-aware/--no-bias-aware", default=None,
                     help="GP with a linear trend; level and region on the detrended mean. Default: the method's."),
        click.option("--delta", default=0.05, show_default=True,
                     type=Quantity(min=0, max=0.5, min_open=True, max_open=True, metavar="PROBABILITY"),
                     help="Confident sets at probability 1 - delta."),
        click.option("--stop-mm2", default=None, type=Quantity("mm²", min=0, min_open=True, metavar="MM2"),
                     help="Stop once the expected misclassified area is below this many mm²."),
        click.option("--budget", default=None, type=click.IntRange(min=1),
                     help="Stop after this many measurements in all."),
        click.option("--gamma", default=gamma, show_default=True, type=Quantity(min=0, max=1, metavar="WEIGHT"),
                     help="UCB / ILS-UCB exploration weight, 0..1."),
        click.option("--alpha", default=alpha, show_default=True,
                     type=Quantity(min=0, max=1, min_open=True, max_open=True, metavar="FRACTION"),
                     help="Implicit level as a fraction between the mean's minimum and maximum, strictly 0..1."),
        click.option("--lengthscale", default=None, type=Quantity("mm", min=0, min_open=True),
                     help="GP lengthscale, mm (default: the method's, else 2.5)."),
        click.option("--kernel", default=None, type=click.Choice(KERNELS),
                     help="GP kernel (default: the method's, else matern32)."),
    )


def run_options(*, iterations: int = 10, batch_size: int = 10, n_initial: int = 5) -> Decorator:
    """``--seed``, ``--iterations``, ``--batch-size``, ``--n-initial``."""
    return _compose(
        seed_option(),
        click.option("--iterations", default=iterations, show_default=True, type=click.IntRange(min=0),
                     help="Adaptive batches after the initial design."),
        click.option("--batch-size", default=batch_size, show_default=True, type=click.IntRange(min=1),
                     help="Points measured per batch."),
        click.option("--n-initial", default=n_initial, show_default=True, type=click.IntRange(min=1),
                     help="Measurements of the initial design."),
    )


def session_options(*, noise: float = 0.01, iterations: int = 10, batch_size: int = 10, n_initial: int = 5,
                    gamma: float = 0.5, alpha: float = 0.5) -> Decorator:
    """The option set of a simulated session, shared by ``simulate`` and ``session run``
    (the same names; each command's protocol gives the defaults)."""
    return _compose(
        method_options(gamma=gamma, alpha=alpha),
        noise_options(noise=noise),
        run_options(iterations=iterations, batch_size=batch_size, n_initial=n_initial),
        set_option(),
    )


#: The option names :func:`session_options` adds (the set ``simulate`` and ``session run`` share).
SESSION_OPTION_NAMES = (
    "--method", "--algorithm", "--level", "--known-level", "--bias-aware", "--delta", "--stop-mm2", "--budget",
    "--gamma", "--alpha", "--lengthscale", "--kernel", "--noise", "--bias", "--seed", "--iterations",
    "--batch-size", "--n-initial", "--set",
)


# --- sizes checked against the memory budget before anything is allocated -----------------
def check_session_size(*, n_grid: int, grid_text: str, n_initial: int, batch_size: int, iterations: int,
                       budget: int | None, sliding: bool, width_m: float = 0.0, height_m: float = 0.0,
                       spacing_m: float | None = None, names: dict[str, str] | None = None) -> None:
    """Refuse a session whose candidate grid, samples, tours or sliding samples would not
    fit the memory budget (palpate.limits), naming the option to change; a one-line
    :class:`click.BadParameter` before any session, file or array exists.

    ``sliding``: the session slides between the batch points sampling every ``spacing_m``
    metres over a ``width_m`` x ``height_m`` workspace (the durable runner: the scalable
    GP beyond 500 samples); otherwise it measures the batch points only (the exact GP).
    ``names`` renames the options in the messages (a sweep names its configuration's keys).
    """
    rename = names or {}
    from palpate.errors import ConfigError
    from palpate.gp.factory import EXACT_MAX
    from palpate.limits import (
        BYTES_PER_CANDIDATE,
        BYTES_PER_SIM_CANDIDATE,
        memory_budget,
        require_budget,
        session_bytes,
    )

    tour = max(n_initial, batch_size)
    per_batch = float(batch_size)
    slide = 0
    if sliding and spacing_m:
        diag = math.hypot(width_m, height_m)
        slide = int(min((tour + 1) * diag / spacing_m, 1e15))
        per_batch = batch_size * (1 + 8e-3 / spacing_m)
    n = n_initial + iterations * per_batch
    if budget is not None:
        n = min(n, budget)
    n = int(min(n, 1e12))
    exact = n <= EXACT_MAX if sliding else True
    per_candidate = BYTES_PER_CANDIDATE if sliding else BYTES_PER_SIM_CANDIDATE

    def need(**kw: Any) -> int:
        args = {"n_grid": n_grid, "n_samples": n, "largest_tour": tour, "exact_gp": exact, "slide_samples": slide,
                "batch": batch_size, "per_candidate": per_candidate, **kw}
        return session_bytes(**args)

    def largest(fits: Callable[[int], bool], hi: int) -> int:
        lo = 0  # the largest k in 0..hi with fits(k), fits monotone
        while lo < hi:
            mid = (lo + hi + 1) // 2
            lo, hi = (mid, hi) if fits(mid) else (lo, mid - 1)
        return lo

    budget_bytes = memory_budget()
    tour_option = "--n-initial" if n_initial >= batch_size else "--batch-size"
    only_grid = {"n_samples": 0, "largest_tour": 0, "slide_samples": 0}
    side = largest(lambda g: need(**{**only_grid, "n_grid": g * g}) <= budget_bytes, 10**6)
    longest = largest(lambda t: need(n_grid=0, n_samples=0, slide_samples=0, largest_tour=t, batch=0) <= budget_bytes, 10**7)
    widest = largest(lambda b: need(**{**only_grid, "batch": b}) <= budget_bytes, 10**7)
    grid_bytes, batch_bytes = need(**only_grid, batch=0), need(**only_grid, n_grid=0) + 16 * batch_size * n_grid
    if grid_bytes >= batch_bytes or widest == 0:
        grid_check = ("--grid", f"{grid_text} ({n_grid:,} candidate points, batches of {batch_size:,})", need(**only_grid),
                      f"--grid {side}" if grid_text.startswith("--grid") else None)
    else:
        grid_check = ("--batch-size", f"batches of {batch_size:,} on {n_grid:,} candidates", need(**only_grid),
                      f"--batch-size {widest}")
    checks = [
        grid_check,
        (tour_option, f"a tour of {tour:,} points", need(n_grid=0, n_samples=0, slide_samples=0, batch=0),
         f"{tour_option} {longest}"),
        ("--spacing-mm", f"{slide:,} samples along one tour", need(n_grid=0, n_samples=0, largest_tour=0, batch=0), None),
        ("--iterations", f"{n:,} samples", need(n_grid=0, largest_tour=0, slide_samples=0, batch=0), None),
        ("--iterations", f"{n:,} samples on {n_grid:,} candidates", need(), None),
    ]
    for option, what, nbytes, most in checks:
        for old_name, new_name in rename.items():
            option, most = option.replace(old_name, new_name), most and most.replace(old_name, new_name)
        try:
            require_budget(nbytes, what, most=most)
        except ConfigError as exc:
            raise click.BadParameter(str(exc), param_hint=f"'{option}'") from exc


def within_trials(ctx: click.Context, param: click.Parameter, value: int) -> int:
    """``--trials``: at most the trials that fit the memory budget (palpate.limits)."""
    from palpate.limits import max_trials

    if value is not None and value > max_trials():
        check_trial_count(value, param_hint="'--trials'")
    return value


def check_trial_count(n: int, param_hint: str = "'--trials'") -> None:
    """Refuse a table of ``n`` trials beyond palpate.limits.max_trials (one line, before any trial)."""
    from palpate.errors import ConfigError
    from palpate.limits import check_trials

    try:
        check_trials(n, "the table")
    except ConfigError as exc:
        raise click.BadParameter(str(exc), param_hint=param_hint) from exc



# --- the one place each configuration is built --------------------------------------------
def method_session_config(*, method: str | None, algorithm: str | None, level_rule: str | None,
                          known_level: float | None, bias_aware: bool | None, stop_mm2: float | None,
                          budget: int | None, lengthscale: float | None, kernel: str | None = None,
                          base: Any = None, overrides: Sequence[str] = ()) -> Any:
    """The :class:`~palpate.gpas.config.SessionConfig` of a method preset on ``base`` (a
    protocol's configuration), with the options that override it (``lengthscale`` in mm,
    converted here) and the ``--set KEY=VALUE`` overrides applied last."""
    from dataclasses import replace

    from palpate.errors import PalpateError
    from palpate.gpas.acquisition import parse_acquisition
    from palpate.gpas.config import SessionConfig, apply_overrides
    from palpate.gpas.methods import method_config

    try:
        cfg = method_config(method, base) if method else (base or SessionConfig())
    except PalpateError as exc:
        raise click.BadParameter(str(exc), param_hint="'--method'") from exc
    if algorithm is not None:
        try:
            parse_acquisition(algorithm)
        except PalpateError as exc:
            raise click.BadParameter(str(exc), param_hint="'--algorithm'") from exc
        cfg = replace(cfg, algorithm=algorithm)
    model = cfg.model
    if lengthscale is not None:
        model = replace(model, lengthscale=mm(lengthscale))
    if kernel is not None:
        model = replace(model, kernel=kernel)
    if bias_aware is not None:
        model = replace(model, trend=bias_aware)
    level = cfg.level
    if known_level is not None:
        level = replace(level, known=known_level, rule="known" if level_rule is None else level_rule)
    elif level_rule is not None:
        level = replace(level, rule=level_rule)
    stop = cfg.stop
    if stop_mm2 is not None:
        stop = replace(stop, misclassified_mm2=stop_mm2)
    if budget is not None:
        stop = replace(stop, budget=budget)
    cfg = replace(cfg, model=model, level=level, stop=stop)
    try:
        return apply_overrides(cfg, overrides)
    except PalpateError as exc:
        raise click.BadParameter(str(exc), param_hint="'--set'") from exc


def protocol_config(*, gamma: float, alpha: float, iterations: int, batch_size: int, n_initial: int,
                    base: Any = None) -> Any:
    """A protocol's session configuration (``base``, else the thesis's simulation protocol)
    with the run options applied."""
    from dataclasses import replace

    from palpate.gpas.config import SessionConfig

    cfg = base or SessionConfig()
    return replace(cfg, gamma=gamma, iterations=iterations, batch_size=batch_size, n_initial=n_initial,
                   level=replace(cfg.level, alpha=alpha))


def trial_spec(*, tumor: str, noise: float, bias: float, seed: int, config: Any, method: str | None) -> Any:
    """The :class:`~palpate.experiments.trial.TrialSpec` of one simulated session."""
    from palpate.experiments.trial import TrialSpec

    return TrialSpec(tumor=tumor, noise=noise, bias=bias, seed=seed, config=config, method=method)


def confidence_defaults(method: str | None) -> Any:
    """The confident sets' settings of ``method`` (:class:`palpate.gpas.methods.Confidence`)."""
    from palpate.gpas.methods import Confidence, get_method

    return get_method(method).confidence if method else Confidence()


def run_spec(config: Any, **fields: Any) -> Any:
    """The :class:`~palpate.runs.runner.RunSpec` of ``session run``: the physical protocol
    with ``fields`` changed (SI units) and ``config`` as its session."""
    from palpate.runs.runner import physical_protocol

    return physical_protocol(session=config, **fields)


def check_methods(names: Sequence[str]) -> tuple[str, ...]:
    """The ``--method`` names of a table command, each checked (a preset, an acquisition or
    a schedule)."""
    from palpate.errors import PalpateError
    from palpate.gpas.methods import get_method

    try:
        for n in names:
            get_method(n)
    except PalpateError as exc:
        raise click.BadParameter(str(exc), param_hint="'--method'") from exc
    return tuple(names)


def template_config(*, lengthscale_mm: float, kernel: str) -> Any:
    """The session template of the table commands (methods that set no lengthscale or
    kernel take these)."""
    from palpate.gpas.config import ModelConfig, SessionConfig

    return SessionConfig(model=ModelConfig(lengthscale=mm(lengthscale_mm), kernel=kernel))


# --- output helpers ---------------------------------------------------------------------
def console() -> Any:
    """A rich console on stdout."""
    from rich.console import Console

    return Console(stderr=False, highlight=False, soft_wrap=True)


def limit_blas() -> None:
    """One BLAS thread in this process."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


class FallbackCount:
    """Level-fit fallbacks counted around a run (:func:`count_fallbacks`)."""

    def __init__(self) -> None:
        self.n = 0
        self.caught: list[Any] = []

    def add_result(self, result: Any) -> None:
        """Add the fallbacks a worker process reports with its result (when it does)."""
        self.n += int(result.level_fallbacks)

    def total(self) -> int:
        """The fallbacks of this process and of the results added."""
        from palpate.gpas.levels import LevelFallbackWarning

        return self.n + sum(1 for w in self.caught if issubclass(w.category, LevelFallbackWarning))

    def summary(self) -> str | None:
        """``"N level-fit fallbacks (implicit level used)"``, or None when there were none."""
        n = self.total()
        return f"{n} level-fit fallback{'s' if n != 1 else ''} (implicit level used)" if n else None


class count_fallbacks:  # noqa: N801 - used as a context manager
    """Capture the level rules' fallback warnings around a run: counted, never printed."""

    def __enter__(self) -> FallbackCount:
        import warnings

        from palpate.gpas.levels import LevelFallbackWarning

        self._ctx = warnings.catch_warnings(record=True)
        self.count = FallbackCount()
        self.count.caught = self._ctx.__enter__()
        warnings.simplefilter("always", LevelFallbackWarning)
        return self.count

    def __exit__(self, *exc: Any) -> None:
        import warnings

        from palpate.gpas.levels import LevelFallbackWarning

        self._ctx.__exit__(*exc)
        for w in self.count.caught:  # every other warning is shown as usual
            if not issubclass(w.category, LevelFallbackWarning):
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
