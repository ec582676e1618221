"""``palpate bench speed``: the operation counts a floor is priced from, and the lines."""

from __future__ import annotations

import math

import pytest

from palpate.bench.speed import SpeedResult, Work, count_work, floor_seconds
from palpate.experiments.trial import TrialSpec, run_trial
from palpate.gp.model import GaussianProcess
from palpate.gpas.config import SessionConfig


def test_counts_cover_every_told_row_and_are_undone() -> None:
    before = GaussianProcess._grid_kernel
    spec = TrialSpec(seed=1, config=SessionConfig(iterations=2))
    with count_work() as work:
        r = run_trial(spec)
    assert GaussianProcess._grid_kernel is before
    n_grid = 200 * 200
    # every told point is a grid candidate: its full row is a gather from the offset
    # table (16 bytes an entry), and the second and third batches read the earlier rows
    assert work.row_bytes >= r.n_measurements * n_grid * 16 + (5 + 15) * n_grid * 8
    rates = {"bandwidth": 1e10, "entry:matern32": 1e-8}
    fl = floor_seconds(work, rates)
    entries = work.kernel_entries.get("matern32", 0)
    assert math.isclose(fl, work.row_bytes / 1e10 + entries * 1e-8)


def test_floor_prices_each_kernel_at_its_own_rate() -> None:
    w = Work(row_bytes=2e9)
    w.entries("se", 1000)
    w.entries("se", 1000)
    w.entries("matern52", 10)
    assert w.kernel_entries == {"se": 2000, "matern52": 10}
    assert math.isclose(floor_seconds(w, {"bandwidth": 1e9, "entry:se": 1e-3, "entry:matern52": 1.0}), 2 + 2 + 10)


def test_lines_show_the_ratios() -> None:
    r = SpeedResult("trial-ils-ucb", 0.1, 7.0, "sklearn loop", 0.09, "105 samples")
    assert math.isclose(r.speedup, 70.0) and math.isclose(r.over_floor, 0.1 / 0.09)
    line = r.line()
    assert "x70.0" in line and "x1.11" in line
    h = SpeedResult("help", 0.2, 0.02, "python -c pass", cost=True)
    assert "x10.0" in h.line()


@pytest.mark.long
def test_the_family_line_is_a_cost_against_the_default_table() -> None:
    from palpate.bench.speed import family_case

    base = SpeedResult("table31-2-workers", 2.0, 4.0, "1 worker(s)")
    r = family_case(("ils-ucb",), trials=1, seed=0, jobs=1, baseline=base)
    assert r.case == "table31-ils-ucb" and r.baseline_seconds == 2.0 and r.cost
    assert "16 trials (1 per cell)" in r.note
    assert f"x{r.seconds / 2.0:.1f}" in r.line()


def test_an_unknown_family_method_is_one_line_before_anything_runs() -> None:
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "palpate", "bench", "speed", "--family", "nope"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "unknown method 'nope'" in p.stderr
