import numpy as np
import pytest

from palpate.experiments.protocols import TABLE31_ROWS, TABLE31_THESIS
from palpate.experiments.table31 import run_table31, table31_specs
from palpate.experiments.trial import TrialSpec, run_trial


def test_thesis_table_is_complete():
    assert len(TABLE31_ROWS) == 8
    cells = [v for row in TABLE31_THESIS.values() for t in row.values() for v in t.values()]
    assert len(cells) == 48
    assert TABLE31_THESIS["noise 1%"]["disk"]["ils-ucb"] == 0.056


def test_common_random_numbers_across_algorithms():
    specs = table31_specs(trials=2)
    by_cell = {}
    for s in specs:
        by_cell.setdefault((s.noise, s.bias, s.tumor), {}).setdefault(s.algorithm, []).append(s.seed)
    for cell in by_cell.values():
        seeds = list(cell.values())
        assert all(x == seeds[0] for x in seeds)
    assert len({s.seed for s in specs}) == 8 * 2 * 2


def test_same_seed_gives_the_same_initial_design_and_result():
    a = run_trial(TrialSpec(tumor="disk", algorithm="evr", seed=5, iterations=0))
    b = run_trial(TrialSpec(tumor="disk", algorithm="ils-ucb", seed=5, iterations=0))
    assert a.error_percent == b.error_percent
    c = run_trial(TrialSpec(tumor="disk", seed=5, iterations=2))
    d = run_trial(TrialSpec(tumor="disk", seed=5, iterations=2))
    assert c.error_percent == d.error_percent


def test_a_small_table_runs_in_processes_and_writes_markdown_and_csv(tmp_path):
    rows = TABLE31_ROWS[:1]
    t = run_table31(trials=2, rows=rows, jobs=2, template=TrialSpec(iterations=4))
    assert set(t.errors) == {("noise 1%", tu, m) for tu in ("disk", "horseshoe") for m in ("evr", "ucb", "ils-ucb")}
    serial = run_table31(trials=2, rows=rows, jobs=1, template=TrialSpec(iterations=4))
    assert t.errors == serial.errors  # processes change nothing
    md, csv_path = t.write(tmp_path)
    assert "(0.056)" in md.read_text()
    lines = csv_path.read_text().splitlines()
    assert len(lines) == 1 + 6
    wins, pairs = t.best_counts()
    assert pairs == 2 and 0 <= wins <= 2


@pytest.mark.slow
def test_ils_ucb_beats_exploration_at_low_noise():
    """End to end, thesis protocol, 3 trials: ILS-UCB's error is below EVR's and a bound."""
    errs = {m: [] for m in ("evr", "ils-ucb")}
    for seed in range(3):
        for m in errs:
            errs[m].append(run_trial(TrialSpec(tumor="disk", algorithm=m, noise=0.01, seed=seed)).error_percent)
    assert np.mean(errs["ils-ucb"]) < np.mean(errs["evr"])
    assert np.mean(errs["ils-ucb"]) < 0.3
