"""Does a method find every tumor, and are its confident sets right over the whole workspace?

    python benchmarks/trust.py METHOD TRIALS [--tumor NAME ...] [--noise F ...] [--seed S] [--jobs 1]

For each (tumor, noise) cell, ``TRIALS`` simulated trials of ``METHOD`` (the thesis's
protocol: 5 random points, then 10 batches of 10; seeds ``SeedSequence([S, cell, trial])``).
For each trial: the boundary error; whether every component of the true tumor was found
(the reported region covers at least half of its area); the number of reported regions;
the hidden-tumor probability at the end (:mod:`palpate.gpas.coverage`); and whether the
confident sets at ``1 - delta`` (the method's own settings,
:attr:`palpate.gpas.methods.Method.confidence`) are right: the outside set holds no tumor
and the inside set no healthy tissue. Prints one Markdown table and the totals; with
``--csv PATH`` also writes one line per trial; ``--set KEY=VALUE`` overrides the method's
configuration.

The defaults are the two-component shapes and two of the thesis's shapes at 1 % and 10 %
noise: the figures of docs/methods.md ("Finding every tumor").
"""

from __future__ import annotations

import argparse
import csv
from typing import Any

import numpy as np
from joblib import Parallel, delayed

DEFAULT_TUMORS = ("two-disks", "rectangle-disk", "horseshoe-disk", "disk", "horseshoe")
DEFAULT_NOISES = (0.01, 0.10)


def one_trial(method: str, tumor: str, noise: float, seed: int, overrides: tuple[str, ...] = ()) -> dict[str, Any]:
    """The outcome of one trial (one BLAS thread)."""
    from threadpoolctl import threadpool_limits

    from palpate.experiments.trial import TrialSpec, simulate
    from palpate.gpas.confidence import band_scale_needed
    from palpate.gpas.config import apply_overrides
    from palpate.gpas.coverage import region_summary
    from palpate.gpas.methods import get_method, method_config

    with threadpool_limits(1):
        conf = get_method(method).confidence
        cfg = apply_overrides(method_config(method), overrides)
        sim = simulate(TrialSpec(tumor=tumor, noise=noise, seed=seed, config=cfg, method=method))
        s, shape = sim.session, sim.truth
        est = s.region()
        parts = list(getattr(shape.geometry, "geoms", [shape.geometry]))
        found = [float(est.intersection(p).area) >= 0.5 * float(p.area) for p in parts]
        cs = s.confident_sets(delta=conf.delta, radius=conf.radius, kernels=conf.kernels, rng=seed)
        inside_ok, outside_ok, inside_excess, outside_excess = cs.check(shape)
        scale = band_scale_needed(cs, s.level(), shape.contains(s.workspace.grid)) if cs.bands is not None else np.nan
        return {
            "tumor": tumor, "noise": noise, "seed": seed, "error": s.metrics(shape).error_percent,
            "components": len(parts), "found": sum(found), "all_found": all(found),
            "regions": region_summary(est).count, "hidden": s.hidden_tumor_probability(),
            "inside_ok": bool(inside_ok), "outside_ok": bool(outside_ok), "inside_excess_mm2": inside_excess,
            "outside_excess_mm2": outside_excess, "unknown_mm2": cs.summary().get("unknown_area_mm2", float("nan")),
            "trend": s.trend, "kernel": s.posterior().kernel, "lengthscale_mm": s.posterior().hyper.lengthscale * 1e3,
            "n": s.n_measurements, "band_scale_needed": scale, "z": cs.z,
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("method", help="a method preset, e.g. adaptive")
    ap.add_argument("trials", type=int, help="trials per cell")
    ap.add_argument("--tumor", action="append", help="a registered tumor (repeat); default: " + ", ".join(DEFAULT_TUMORS))
    ap.add_argument("--noise", action="append", type=float, help="noise fraction (repeat); default 0.01 and 0.1")
    ap.add_argument("--seed", type=int, default=20, help="base seed")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--csv", help="write one line per trial here")
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE override of the method's config (repeat)")
    args = ap.parse_args()
    tumors = tuple(args.tumor or DEFAULT_TUMORS)
    noises = tuple(args.noise or DEFAULT_NOISES)
    cells = [(t, n) for t in tumors for n in noises]
    jobs = [(ci, k) for k in range(args.trials) for ci in range(len(cells))]  # every cell early in a partial run

    def seed(ci: int, k: int) -> int:
        return int(np.random.SeedSequence([args.seed, ci, k]).generate_state(1)[0])

    res = []
    fh = open(args.csv, "w", newline="") if args.csv else None  # noqa: SIM115 - streamed as trials finish
    writer = None
    for r in Parallel(n_jobs=args.jobs, return_as="generator")(
            delayed(one_trial)(args.method, *cells[ci], seed(ci, k), tuple(args.set)) for ci, k in jobs):
        res.append(r)
        if fh is not None:
            if writer is None:
                writer = csv.DictWriter(fh, fieldnames=list(r))
                writer.writeheader()
            writer.writerow(r)
            fh.flush()
    if fh is not None:
        fh.close()
    sets = f" with {', '.join(args.set)}" if args.set else ""
    print(f"{args.method}{sets}, {args.trials} trials per cell, base seed {args.seed}\n")
    print("| tumor | noise | error % (mean) | all components found | regions (mean) | hidden-tumor prob. (max) "
          "| outside set holds no tumor | inside set no healthy tissue | trend chosen |")
    print("|---|---|---|---|---|---|---|---|---|")
    for ci, (tumor, noise) in enumerate(cells):
        rs = [r for (c, _), r in zip(jobs, res, strict=True) if c == ci]
        print(f"| {tumor} | {noise * 100:g} % | {np.mean([r['error'] for r in rs]):.3f} | "
              f"{sum(r['all_found'] for r in rs)}/{len(rs)} | {np.mean([r['regions'] for r in rs]):.2f} | "
              f"{max(r['hidden'] for r in rs):.3f} | {sum(r['outside_ok'] for r in rs)}/{len(rs)} | "
              f"{sum(r['inside_ok'] for r in rs)}/{len(rs)} | {sum(r['trend'] for r in rs)}/{len(rs)} |")
    n = len(res)
    from palpate.gpas.confidence import calibration_of

    scales = [r["band_scale_needed"] for r in res if np.isfinite(r["band_scale_needed"])]
    cal, q = calibration_of([(r["inside_ok"], r["outside_ok"]) for r in res], scales)
    print(f"\nall: outside set right in {cal.outside_ok}/{n}, inside set right in {cal.inside_ok}/{n}, both in "
          f"{cal.both_ok}/{n}; every component found in {sum(r['all_found'] for r in res)}/{n}")
    if q is not None:
        print(f"calibration: the 95 % quantile over {len(scales)} trials of the factor the band z sigma_h needs for "
              f"the grid to be classified right is {q:.3f} (at most 1: the band is wide enough); "
              f"z mean {np.mean([r['z'] for r in res]):.2f}")


if __name__ == "__main__":
    main()
