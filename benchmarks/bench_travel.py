"""Benchmark: choosing a travel-aware batch of 10 with its path, against the thesis's rule.

A GP on the physical protocol's 100 x 100 grid holds ``--samples`` fused along-path
samples (default 5,000, on a sliding path over the disk phantom); each rule chooses a
batch of 10 from the same state: the travel-aware rule (:mod:`palpate.gpas.travel`, the
batch and its path together) and the thesis's (:func:`palpate.gpas.planning.select_batch`
then :func:`palpate.gpas.planning.plan_tour`). The target is an interactive choice: under
200 ms for the batch with its path at 5,000 samples.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_travel.py [--samples 5000] [--repeat 5] [--model auto]

Prints the median and the worst of ``--repeat`` choices per rule, in milliseconds, and
the path length of each rule's batch.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from palpate.geometry import Workspace  # noqa: E402
from palpate.gp.factory import make_model  # noqa: E402
from palpate.gpas.acquisition import ILSUCB  # noqa: E402
from palpate.gpas.planning import plan_tour, select_batch  # noqa: E402
from palpate.gpas.travel import TravelCost, select_travel_batch  # noqa: E402
from palpate.paths import sample_path  # noqa: E402
from palpate.runs import protocol  # noqa: E402
from palpate.runs.protocol import physical_session_config  # noqa: E402
from palpate.tissue import SigmoidTissue  # noqa: E402
from palpate.tissue.phantoms import physical_phantom  # noqa: E402


def fused_gp(n: int, kind: str, seed: int = 0):  # noqa: ANN201 - a GridModel
    """A GP holding ``n`` samples taken every mm along a random sliding path."""
    ws = Workspace(protocol.WIDTH, protocol.HEIGHT, (0.0, 0.0), protocol.GRID, protocol.GRID)
    tissue = SigmoidTissue(physical_phantom("disk").shape(ws), ws, noise=protocol.NOISE)
    rng = np.random.default_rng(seed)
    waypoints = rng.uniform([0, 0], [ws.width, ws.height], size=(max(2, n // 20), 2))
    pts = sample_path(waypoints, protocol.SPACING)[:n]
    cfg = physical_session_config()
    gp = make_model(len(pts), ws.grid, hyper=cfg.model.hyper(), mean=cfg.model.gp_mean, bounds=ws.bounds, kind=kind,
                    sample_spacing=protocol.SPACING)
    gp.add(pts, tissue.measure(pts, rng))
    return gp, ws, tissue


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--model", choices=["auto", "exact", "local"], default="auto")
    args = ap.parse_args()
    t0 = time.perf_counter()
    gp, ws, tissue = fused_gp(args.samples, args.model)
    print(f"{type(gp).__name__} with {gp.n} samples on a {ws.nx} x {ws.ny} grid (built in {time.perf_counter() - t0:.1f} s)")
    acq = ILSUCB(protocol.GAMMA)
    y = gp.y
    level = float(y.min() + protocol.ALPHA * (y.max() - y.min()))
    start = np.array([ws.width / 2, ws.height / 2])
    cost = TravelCost(protocol.SPEED, protocol.SPACING, protocol.OVERHEAD_S)
    _ = gp.grid_variance, gp.grid_mean  # the posterior on the grid is the model's, not the rule's

    def travel() -> float:
        _, tour = select_travel_batch(gp, acq, level, 10, workspace=ws, start=start, cost=cost,
                                      candidates=protocol.CANDIDATES)
        return tour.length

    def points() -> float:
        b = select_batch(gp, acq, level, 10)
        return plan_tour(b.points, start=start).length

    for name, fn in (("travel-aware batch + path", travel), ("thesis batch + tour", points)):
        times, length = [], 0.0
        for _ in range(args.repeat):
            t = time.perf_counter()
            length = fn()
            times.append(time.perf_counter() - t)
        ms = np.array(times) * 1e3
        print(f"{name:<28} median {np.median(ms):7.1f} ms   worst {ms.max():7.1f} ms   path {length * 1e3:6.1f} mm")


if __name__ == "__main__":
    main()
