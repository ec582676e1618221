"""The drift-aware model against a known drift: the table of docs/recordings.md.

    python benchmarks/drift_sweeps.py [--kind row --kind ramp --kind partial] [--seeds 0-9]

Rasters the physical disk phantom (:func:`palpate.runs.sweeps.simulated_sweep`) once
without drift and once with each ``ProbeDrift`` kind (0.3 of the tissue's range) per
seed, and prints per sweep the boundary error (% of the workspace) with and without the
drift, the model chosen and whether the line per row was kept (with its gain in nats),
then per kind the mean errors, their ratio, and on how many drift-free sweeps a model
other than ``none`` was chosen. One process, one BLAS thread; about 10 s per sweep on 2
cores.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", action="append", choices=("row", "ramp", "partial"), default=None)
    ap.add_argument("--seeds", type=_seeds, default=list(range(10)), help="e.g. 0-9 or 10,11,12 (default 0-9)")
    a = ap.parse_args()
    from threadpoolctl import threadpool_limits

    from palpate.probe.drift import ProbeDrift
    from palpate.runs.sweeps import SweptPhantom, boundary_error, simulated_sweep

    warnings.simplefilter("ignore")
    ph = SweptPhantom()
    ws, shape = ph.workspace(), ph.shape()
    base: dict[int, tuple[float, str]] = {}
    with threadpool_limits(1):
        for kind in a.kind or ["row", "ramp", "partial"]:
            with_drift, without = [], []
            for seed in a.seeds:
                if seed not in base:
                    b = simulated_sweep(ph, ProbeDrift(), seed=seed)
                    base[seed] = (boundary_error(b, shape, ws), b.info["drift"]["model"])
                d = simulated_sweep(ph, ProbeDrift(kind, 0.3, seed=seed), seed=seed)
                info = d.info["drift"]
                with_drift.append(boundary_error(d, shape, ws))
                without.append(base[seed][0])
                gain = "" if info["slope_gain"] is None else f" ({info['slope_gain']:+.1f} nats)"
                print(f"{kind:8s} seed {seed:2d}: {with_drift[-1]:.3f} % with drift, {without[-1]:.3f} % without; "
                      f"model {info['model']}, line per row {'kept' if info['slope'] else 'not kept'}{gain}", flush=True)
            chosen = sum(base[s][1] != "none" for s in a.seeds)
            print(f"{kind}: {np.mean(with_drift):.3f} % / {np.mean(without):.3f} % = {np.mean(with_drift) / np.mean(without):.2f}x; "
                  f"a model chosen on {chosen} of {len(a.seeds)} sweeps without drift", flush=True)


if __name__ == "__main__":
    main()
