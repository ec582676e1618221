"""One progress bar for every command that runs more than a few seconds.

:func:`tracked` shows a rich progress bar on standard error when it is a terminal (or
with ``PALPATE_PROGRESS=1``), and nothing at all on a pipe, in a file or with
``--json`` (``quiet``): what a command prints on standard output stays the same either
way. Its :class:`Tracker` counts work items: ``advance()``, ``done(i, result)`` (the
``on_result`` callback of the experiment runners) or ``update(completed, total)``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["Tracker", "tracked", "progress_shown"]


def progress_shown(*, quiet: bool = False) -> bool:
    """Whether a bar would be drawn: not ``quiet``, and standard error a terminal or
    ``PALPATE_PROGRESS=1`` (``PALPATE_PROGRESS=0`` turns it off)."""
    if quiet:
        return False
    env = os.environ.get("PALPATE_PROGRESS", "")
    if env in ("0", "1"):
        return env == "1"
    import sys

    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):
        return False


class Tracker:
    """The counter of one :func:`tracked` bar (a no-op when no bar is shown)."""

    def __init__(self, bar: Any = None, task: Any = None, console: Any = None) -> None:
        self._bar = bar
        self._task = task
        self._console = bar.console if bar is not None else console
        #: Work items counted so far.
        self.completed = 0

    def advance(self, n: int = 1) -> None:
        """Count ``n`` more items done."""
        self.completed += n
        if self._bar is not None:
            self._bar.advance(self._task, n)

    def print(self, *objects: Any, **kw: Any) -> None:
        """Print on the command's console, above the bar while one is drawn there (nothing
        when the bar was given no console and draws none)."""
        if self._console is not None:
            self._console.print(*objects, **kw)

    def done(self, i: int, result: Any = None) -> None:
        """``on_result(i, result)`` of the runners: one item done."""
        self.advance()

    def update(self, *, completed: int | None = None, total: int | None = None, description: str | None = None) -> None:
        """Set the count, the total or the label."""
        if completed is not None:
            self.completed = int(completed)
        if self._bar is not None:
            kw: dict[str, Any] = {}
            if completed is not None:
                kw["completed"] = completed
            if total is not None:
                kw["total"] = total
            if description is not None:
                kw["description"] = description
            self._bar.update(self._task, **kw)


@contextmanager
def tracked(label: str, total: int | None = None, *, quiet: bool = False, unit: str = "",
            console: Any = None) -> Iterator[Tracker]:
    """A progress bar ``label`` over ``total`` items (None: a count without an end) on
    standard error; a silent :class:`Tracker` on a pipe or when ``quiet`` (``--json``).

    ``console``: a rich console the command prints its own lines on (standard output);
    the bar is drawn there instead, when it is a terminal, and the command prints through
    :meth:`Tracker.print` so that its lines land above the bar.
    """
    if console is not None:
        env = os.environ.get("PALPATE_PROGRESS", "")
        shown = not quiet and (env == "1" or (env != "0" and bool(console.is_terminal)))
    else:
        shown = progress_shown(quiet=quiet)
    if not shown:
        yield Tracker(console=console)
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    if console is None:
        from rich.console import Console

        console = Console(stderr=True, highlight=False, force_terminal=os.environ.get("PALPATE_PROGRESS") == "1" or None)
    columns: list[Any] = [TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn()]
    if unit:
        columns.append(TextColumn(unit))
    columns += [TimeElapsedColumn(), TimeRemainingColumn()]
    with Progress(*columns, console=console, transient=False) as bar:
        yield Tracker(bar, bar.add_task(label, total=total))
