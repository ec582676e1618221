"""Scheduling a table's trials on worker processes: every trial once, longest first,
chunks that shrink to single trials at the end, results identical to a serial run."""

from __future__ import annotations

from palpate.experiments.sweep import expected_cost, run_trials, schedule
from palpate.experiments.table31 import table31_specs
from palpate.experiments.trial import TrialSpec
from palpate.gpas.config import SessionConfig


def test_schedule_covers_every_trial_once_longest_first() -> None:
    short = [TrialSpec(seed=s, config=SessionConfig(iterations=2)) for s in range(30)]
    long_ = [TrialSpec.for_method("plateau", seed=s) for s in range(10)]
    specs = short + long_
    chunks = schedule(specs, 2)
    flat = [i for c in chunks for i in c]
    assert sorted(flat) == list(range(len(specs)))
    costs = [expected_cost(specs[i]) for i in flat]
    assert costs == sorted(costs, reverse=True)
    assert expected_cost(long_[0]) > expected_cost(short[0])
    assert len(chunks[-1]) == 1 and len(chunks[-2]) == 1


def test_table31_schedule_has_no_long_tail() -> None:
    specs = table31_specs()
    assert len(specs) == 240
    chunks = schedule(specs, 2)
    # the last quarter of the chunks holds few trials each: the tail is short
    sizes = [len(c) for c in chunks]
    assert max(sizes) <= 8 and sizes[-4:] == [1, 1, 1, 1]
    assert sum(sizes) == 240


def test_chunked_workers_match_a_serial_run() -> None:
    specs = [TrialSpec(tumor=t, seed=s, config=SessionConfig(iterations=2)) for t in ("disk", "horseshoe")
             for s in range(3)]
    seen: list[int] = []
    par = run_trials(specs, jobs=2, on_result=lambda i, r: seen.append(i))
    ser = run_trials(specs, jobs=1)
    assert sorted(seen) == list(range(len(specs)))
    assert [r.metrics for r in par] == [r.metrics for r in ser]
    assert [r.spec for r in par] == specs
