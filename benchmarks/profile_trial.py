"""Where one Table 3.1 trial spends its time, by stage.

    OPENBLAS_NUM_THREADS=1 python benchmarks/profile_trial.py --method ils-ucb [--repeats 5]

Runs the trial (horseshoe, 1 % noise, 105 samples, 40,000-point grid, seed 0) under
cProfile with a CPU-time clock (so other load on the cores inflates it less than wall
time) and attributes the time to the stages of a session: grid updates (the told
batch's rows), acquisitions and fantasies (the batch rule), contouring and distances,
level fits, kernel selection, tours, posterior snapshots, the final metrics, the
simulated tissue. ``--plain`` runs the trials without cProfile and prints their median CPU
time (for comparing two versions, and for a sampling profiler):

    py-spy record -r 500 -f raw -o trial.txt -- python benchmarks/profile_trial.py --method plateau --plain
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from palpate.experiments.trial import TrialSpec, run_trial  # noqa: E402

#: stage -> (function name, caller name or None): the stage's time is the cumulative time
#: of that function (called from that caller only, when given).
STAGES = {
    "grid updates (tell)": [("add", "tell")],
    "kernel selection": [("select_kernel", None)],
    "fantasies (batch variance updates)": [("add", "_select_pruned"), ("add", "_select_pruned_picks"), ("add", "select_batch"),
                                           ("fantasy", None)],
    "batch rule (acquisition, argmax)": [("select_batch", None)],
    "level fits (sigmoid)": [("_fit", "compute")],
    "contouring and distances": [("signed_distance_to_level", None)],
    "level rule (other)": [("level_estimate", None)],
    "tours": [("plan_tour", None)],
    "posterior snapshots": [("of", "posterior")],
    "final metrics": [("metrics", None)],
    "simulated tissue": [("measure", "run_session")],
}


def _cum(stats: pstats.Stats, name: str, caller: str | None) -> float:
    total = 0.0
    for (_file, _line, fn), (_cc, _nc, _tt, ct, callers) in stats.stats.items():  # type: ignore[attr-defined]
        if fn != name:
            continue
        if caller is None:
            total += ct
        else:
            total += sum(v[3] for (_f, _l, c), v in callers.items() if c == caller)
    return total


def breakdown(method: str, repeats: int, seed: int = 0) -> tuple[float, dict[str, float]]:
    spec = TrialSpec.for_method(method, tumor="horseshoe", noise=0.01, seed=seed)
    run_trial(spec)
    prof = cProfile.Profile(time.process_time)
    prof.enable()
    for _ in range(repeats):
        run_trial(spec)
    prof.disable()
    stats = pstats.Stats(prof)
    total = _cum(stats, "run_trial", None) / repeats
    raw = {k: sum(_cum(stats, f, c) for f, c in v) / repeats for k, v in STAGES.items()}
    out = dict(raw)
    # nested stages: report each exclusive of the ones inside it
    out["batch rule (acquisition, argmax)"] -= raw["fantasies (batch variance updates)"]
    out["level rule (other)"] -= raw["level fits (sigmoid)"] + raw["contouring and distances"]
    out["other (Python, bookkeeping)"] = total - sum(out.values())
    return total, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--method", default="ils-ucb")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plain", action="store_true",
                    help="run the trials without cProfile and print their median CPU time (also for py-spy)")
    args = ap.parse_args()
    if args.plain:
        spec = TrialSpec.for_method(args.method, tumor="horseshoe", noise=0.01, seed=args.seed)
        run_trial(spec)  # imports and first-call set-up outside the timing
        cpu = []
        for _ in range(args.repeats):
            t0 = time.process_time()
            run_trial(spec)
            cpu.append(time.process_time() - t0)
        cpu.sort()
        print(f"{args.method}: {cpu[len(cpu) // 2] * 1e3:.1f} ms CPU per trial without a profiler "
              f"(median of {args.repeats}, fastest {cpu[0] * 1e3:.1f} ms, seed {args.seed})")
        return 0
    total, parts = breakdown(args.method, args.repeats, args.seed)
    print(f"{args.method}: {total * 1e3:.1f} ms CPU per trial under cProfile (mean of {args.repeats}, seed {args.seed})")
    for k, v in sorted(parts.items(), key=lambda kv: -kv[1]):
        print(f"  {k:<38} {v * 1e3:7.1f} ms  {100 * v / total:5.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
