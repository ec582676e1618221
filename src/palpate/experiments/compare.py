"""Paired comparisons of methods run on the same seeds (common random numbers).

Trial ``t`` of a (row, tumor) cell has the same seed, initial design and noise stream for
every method, so the per-trial difference ``error(method) - error(baseline)`` removes
most of the between-trial variance. :func:`paired` summarises one cell;
:func:`compare_table` every cell of a :class:`palpate.experiments.table31.Table31`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from palpate.errors import ConfigError, DataError
from palpate.experiments.table31 import Table31

__all__ = ["Paired", "paired", "compare_table", "paired_markdown"]


@dataclass(frozen=True)
class Paired:
    """One cell's paired comparison of ``method`` against ``baseline``.

    ``wins`` counts trials where the method's error is strictly lower, ``n`` the trials;
    ``mean_diff`` and ``stderr_diff`` are of ``method - baseline`` (% of the search area,
    negative = better); ``mean_method``/``mean_baseline`` the cell means.
    """

    row: str
    tumor: str
    method: str
    baseline: str
    n: int
    wins: int
    mean_diff: float
    stderr_diff: float
    mean_method: float
    mean_baseline: float

    def __post_init__(self) -> None:
        if not (0 <= self.wins <= self.n):
            raise DataError(f"wins must be in [0, n={self.n}]; got {self.wins}")


def paired(method_errors: Sequence[float], baseline_errors: Sequence[float], *, row: str = "", tumor: str = "",
           method: str = "", baseline: str = "") -> Paired:
    """Paired summary of two equally long, seed-aligned lists of errors (%)."""
    a = np.asarray(method_errors, dtype=np.float64)
    b = np.asarray(baseline_errors, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1 or len(a) == 0:
        raise DataError(f"paired errors must be two non-empty lists of the same length; got {a.shape} and {b.shape}")
    d = a - b
    se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else 0.0
    return Paired(row, tumor, method, baseline, len(d), int((d < 0).sum()), float(d.mean()), se, float(a.mean()), float(b.mean()))


def compare_table(table: Table31, *, baseline: str, methods: Sequence[str] | None = None) -> list[Paired]:
    """Paired comparisons of ``methods`` (default: all but the baseline) against ``baseline``."""
    if baseline not in table.methods:
        raise ConfigError(f"baseline {baseline!r} is not in the table's methods {list(table.methods)}")
    others = [m for m in (methods or table.methods) if m != baseline]
    out = []
    for row in table.rows:
        for tumor in table.tumors:
            base = table.errors[(row.label, tumor, baseline)]
            for m in others:
                out.append(paired(table.errors[(row.label, tumor, m)], base, row=row.label, tumor=tumor, method=m, baseline=baseline))
    return out


def paired_markdown(rows: Sequence[Paired]) -> str:
    """A Markdown table of paired comparisons."""
    lines = ["| row | tumor | method | mean | baseline mean | mean diff ± s.e. | wins |", "|---|---|---|---|---|---|---|"]
    for p in rows:
        lines.append(
            f"| {p.row} | {p.tumor} | {p.method} | {p.mean_method:.3f} | {p.mean_baseline:.3f} ({p.baseline}) | "
            f"{p.mean_diff:+.3f} ± {p.stderr_diff:.3f} | {p.wins}/{p.n} |"
        )
    return "\n".join(lines) + "\n"
