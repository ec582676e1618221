"""The root ``palpate`` command group and the one error path of every command.

Every group and command of the CLI is a :class:`PalpateGroup` / :class:`PalpateCommand`:
a bad input of any kind (a click usage error, a :class:`~palpate.errors.PalpateError`,
an ``OSError`` on the user's files, a file that does not decode or parse) ends as ONE
line ``Error: ...`` on stderr with exit status 2, whichever group it comes from.

The command modules are imported only when their command is looked up, and they import
numpy, matplotlib, dask and the numeric subpackages inside the command bodies, so
``palpate --help`` and every ``--help`` start without them.
"""

from __future__ import annotations

import errno
import importlib
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import click

from palpate.errors import PalpateError
from palpate.limits import DEFAULT_MEMORY_BUDGET_MB, MEMORY_BUDGET_ENV

__all__ = ["main", "PalpateGroup", "PalpateCommand", "UsageFailure", "user_errors", "EXIT_BAD_INPUT"]

#: Exit status of every bad input, in every command group.
EXIT_BAD_INPUT = 2

CONTEXT_SETTINGS: dict[str, Any] = {"help_option_names": ["-h", "--help"]}

EPILOG = """\b
Shell completion (bash; zsh_source and fish_source for the other shells):
  eval "$(_PALPATE_COMPLETE=bash_source palpate)"
Also runs as `python -m palpate`."""


class UsageFailure(click.ClickException):
    """A bad input: printed as one line, exit status 2."""

    exit_code = EXIT_BAD_INPUT


def one_line(text: str) -> str:
    """``text`` with its line breaks and runs of blanks folded to single spaces."""
    return " ".join(str(text).split())


def _os_message(exc: OSError) -> str:
    name = exc.filename if exc.filename is not None else ""
    reason = exc.strerror or exc.__class__.__name__
    return f"{name}: {reason}" if name else str(exc) or reason


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn the errors a user's input causes into :class:`UsageFailure` (one line, status 2)."""
    try:
        yield
    except click.ClickException:
        raise
    except PalpateError as exc:
        raise UsageFailure(one_line(str(exc))) from exc
    except UnicodeError as exc:
        raise UsageFailure(f"cannot decode the file as text: {one_line(str(exc))}") from exc
    except RecursionError as exc:
        raise UsageFailure("cannot parse the input: it is nested too deeply") from exc
    except OSError as exc:
        if exc.errno == errno.EPIPE:
            raise
        raise UsageFailure(one_line(_os_message(exc))) from exc
    except Exception as exc:
        # json, tomllib and csv are imported by the commands that read such files, not here.
        if not _is_parse_error(exc):
            raise
        raise UsageFailure(f"cannot parse the file: {one_line(str(exc))}") from exc


def _is_parse_error(exc: BaseException) -> bool:
    """A ``json.JSONDecodeError``, ``tomllib.TOMLDecodeError`` or ``csv.Error`` (without
    importing any of them: an exception of a module never imported cannot occur)."""
    kinds = [getattr(sys.modules.get(mod), name, None) for mod, name in
             (("json", "JSONDecodeError"), ("tomllib", "TOMLDecodeError"), ("csv", "Error"))]
    return any(k is not None and isinstance(exc, k) for k in kinds)


class _OneLineErrors:
    """``main`` and ``invoke`` of every palpate command: the one error path."""

    def invoke(self, ctx: click.Context) -> Any:
        with user_errors():
            return super().invoke(ctx)  # type: ignore[misc]

    def main(self, args: Any = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)  # type: ignore[misc]
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)  # type: ignore[misc]
        except click.ClickException as exc:
            click.echo(f"Error: {one_line(exc.format_message())}", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except click.Abort:
            click.echo("Aborted!", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) and not isinstance(rv, bool) else 0)


class PalpateCommand(_OneLineErrors, click.Command):
    """A palpate command (one-line errors, exit status 2)."""


class PalpateGroup(_OneLineErrors, click.Group):
    """A palpate command group; ``lazy`` maps command names to ``"module:attribute"``,
    imported only when the command is looked up."""

    command_class = PalpateCommand
    group_class = type  # subgroups are PalpateGroups too

    def __init__(self, *args: Any, lazy: dict[str, str] | None = None, summaries: dict[str, str] | None = None,
                 **kwargs: Any) -> None:
        kwargs.setdefault("context_settings", dict(CONTEXT_SETTINGS))
        super().__init__(*args, **kwargs)
        self.lazy = dict(lazy or {})
        self.summaries = dict(summaries or {})

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """The command list; a lazy command not yet imported shows its entry of
        ``summaries`` (its short help), so listing the commands imports none of them."""
        names = [n for n in self.list_commands(ctx) if not (n in self.commands and self.commands[n].hidden)]
        if not names:
            return
        limit = formatter.width - 6 - max(len(n) for n in names)
        rows = []
        for name in names:
            if name in self.commands or name not in self.summaries:
                cmd = self.get_command(ctx, name)
                if cmd is None or cmd.hidden:
                    continue
                rows.append((name, cmd.get_short_help_str(limit)))
            else:
                rows.append((name, click.Command(name, help=self.summaries[name]).get_short_help_str(limit)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *self.lazy})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self.lazy and cmd_name not in self.commands:
            module, _, attr = self.lazy[cmd_name].partition(":")
            cmd = getattr(importlib.import_module(module), attr)
            self.add_command(cmd, cmd_name)
        return super().get_command(ctx, cmd_name)


COMMANDS: dict[str, str] = {
    "demo": "palpate.cli.simulate:demo",
    "simulate": "palpate.cli.simulate:simulate",
    "table31": "palpate.cli.tables:table31",
    "table32": "palpate.cli.tables:table32",
    "convergence": "palpate.cli.tables:convergence",
    "compare": "palpate.cli.tables:compare",
    "sweep": "palpate.cli.sweep:sweep",
    "session": "palpate.cli.session:session_group",
    "probe": "palpate.cli.probe:probe_group",
    "bench": "palpate.cli.bench:bench",
    "examples": "palpate.cli.examples:examples_group",
}


#: The short help of each command in :data:`COMMANDS` (the first sentence of its
#: docstring), shown by ``palpate --help`` without importing the command's module.
SUMMARIES: dict[str, str] = {
    "demo": "One simulated session on the thesis's horseshoe (1 % noise), the adaptive method by default.",
    "simulate": "One simulated palpation session of a named or drawn tumor, reported after every batch.",
    "table31": "Reproduce the thesis's Table 3.1 (48 cells) beside its published numbers.",
    "table32": "Thesis Table 3.2 (physical protocol) on the simulated dVRK: the raster, ILS-UCB with the thesis's batch rule, and travel-aware batches with lag correction (at the thesis's level and at the data-driven plateau level).",
    "convergence": "Reproduce Figure 3.3: error against iteration for the three algorithms.",
    "compare": "Run several methods on the same seeds and print paired per-seed differences.",
    "sweep": "Run the trials of CONFIG (JSON or TOML: a list of trials, or base + grid + repeats).",
    "session": "Palpation sessions stored in a crash-safe log: run, resume, list, export, show, import.",
    "probe": "The PALP probe: characterize recordings, stream live, calibrate.",
    "bench": "Benchmarks (wall-clock times: run them on a quiet machine).",
    "examples": "Example recordings shipped with palpate (use them as example:NAME).",
}


def _set_budget(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    """``--memory-budget-mb``: the budget of palpate.limits for this command (via its environment variable)."""
    if value is None:
        return None
    import math
    import os

    if not (math.isfinite(value) and 16 <= value <= 1 << 20):
        raise click.BadParameter(f"must be a number of MiB in 16..{1 << 20}; got {value:g}", ctx=ctx, param=param)
    os.environ[MEMORY_BUDGET_ENV] = f"{value:g}"
    return value


@click.group(cls=PalpateGroup, lazy=COMMANDS, summaries=SUMMARIES, epilog=EPILOG)
@click.version_option(package_name="palpate", help="Show the version and exit.")
@click.option("--memory-budget-mb", type=float, default=None, expose_value=False,
              is_eager=True, callback=_set_budget, metavar="MIB",
              help=f"Memory budget of every size check, MiB (default ${MEMORY_BUDGET_ENV} or {DEFAULT_MEMORY_BUDGET_MB}).")
def main() -> None:
    """palpate: autonomous robotic palpation and tumor-boundary localization.

    Start with `palpate demo`. Every result printed carries the seed that reproduces it.
    Lengths on the command line are in millimetres; noise and bias are fractions of the
    stiffness range. A bad input exits with status 2 and one line on stderr.
    """


if __name__ == "__main__":  # pragma: no cover
    main()
