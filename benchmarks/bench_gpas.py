"""Benchmark: one Table 3.1 trial and the whole default Table 3.1, against a baseline.

The baseline is what a user would write with scikit-learn: refit
``GaussianProcessRegressor`` with the same fixed kernel and predict the whole
40,000-point grid after every point of every batch (hallucinating the mean as the
value, which leaves the mean unchanged, as the batch rule requires). Both run
single-threaded in this process; the table runs on 2 worker processes.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_gpas.py [--table] [--seed 0]

Prints seconds per trial, the ratio, and how many of the 100 chosen points agree.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from palpate.bench.speed import sklearn_trial  # noqa: E402  (the scikit-learn refit loop)
from palpate.experiments.trial import TrialSpec, simulate  # noqa: E402
from palpate.geometry import thesis_workspace  # noqa: E402
from palpate.gpas import Plan  # noqa: E402


def palpate_trial(spec: TrialSpec) -> tuple[float, list[np.ndarray]]:
    """palpate's session on the same trial; returns seconds and the chosen points."""
    picks: list[np.ndarray] = []

    def keep(plan: Plan) -> None:
        if plan.kind == "adaptive":
            picks.append(np.asarray(plan.points))

    t0 = time.perf_counter()
    simulate(spec, workspace=thesis_workspace(), on_plan=keep)
    return time.perf_counter() - t0, picks


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5, help="palpate trials to time (median)")
    ap.add_argument("--table", action="store_true", help="also time the whole default table31 on 2 workers")
    args = ap.parse_args()
    spec = TrialSpec.for_method("ils-ucb", tumor="horseshoe", noise=0.01, seed=args.seed)
    with threadpool_limits(1):
        palpate_trial(spec)  # warm up imports and caches
        ours = [palpate_trial(spec.with_(seed=args.seed + r)) for r in range(args.repeats)]
        t_ours = float(np.median([t for t, _ in ours]))
        t_base, base_picks = sklearn_trial(spec)
    same = sum(
        len({p.tobytes() for p in a} & {p.tobytes() for p in b}) for a, b in zip(ours[0][1], base_picks, strict=True)
    )
    print(f"one Table 3.1 trial (horseshoe, ILS-UCB, 105 samples, 40,000-point grid), single-threaded, seed {args.seed}:")
    print(f"  baseline (scikit-learn refit + grid predict per pick): {t_base:8.3f} s")
    print(f"  palpate (incremental Cholesky, rank-1 grid updates):   {t_ours:8.3f} s  (median of {args.repeats})")
    print(f"  speed-up: {t_base / t_ours:6.1f}x   (target >= 20x); same chosen points: {same}/100")
    if args.table:
        from palpate.experiments.table31 import run_table31

        t0 = time.perf_counter()
        table = run_table31(trials=5, seed=0, jobs=2)
        t_table = time.perf_counter() - t0
        est_base = t_base * 240 / 2
        print("whole default Table 3.1 (240 trials) on 2 worker processes:")
        print(f"  palpate: {t_table:7.1f} s (target < 30 s); baseline estimate 240 x {t_base:.2f} s / 2 workers = {est_base:7.0f} s")
        print(f"  speed-up: {est_base / t_table:6.1f}x; ILS-UCB lowest in {table.best_counts()[0]} of 16 pairs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
