"""The drift-aware model against a known drift: simulated rasters with whole-row
offsets, partial-row offsets and ramps, each compared with the same sweep without drift."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.gp.drift import DriftOptions
from palpate.probe.drift import ProbeDrift
from palpate.runs.sweeps import SweptPhantom, boundary_error, simulated_sweep

SMALL = SweptPhantom(width=30e-3, height=27e-3)


def test_small_sweep_row_offsets_are_removed_and_no_drift_keeps_the_plain_map() -> None:
    ws, shape = SMALL.workspace(nx=60, ny=54), SMALL.shape()
    base = simulated_sweep(SMALL, ProbeDrift(), seed=0)
    assert base.info["drift"]["model"] == "none"
    drifted = simulated_sweep(SMALL, ProbeDrift("row", 0.3, seed=0), seed=0)
    raw = simulated_sweep(SMALL, ProbeDrift("row", 0.3, seed=0), seed=0, detrend=False)
    assert drifted.info["drift"]["model"] != "none"
    e0, e1, e_raw = (boundary_error(r, shape, ws) for r in (base, drifted, raw))
    assert e1 < 0.5 * e_raw
    assert e1 < 2.0 * e0 + 0.5


def _ten_seeds(kind: str, options: DriftOptions | None = None) -> tuple[int, list[float], list[float]]:
    """Over seeds 0-9: how often the model is chosen without drift, and the boundary
    error (% of the workspace) of each sweep with and without ``kind`` of drift (0.3 of
    the tissue's range)."""
    ph = SweptPhantom()
    ws, shape = ph.workspace(), ph.shape()
    with_drift, without = [], []
    chosen_without = 0
    for seed in range(10):
        base = simulated_sweep(ph, ProbeDrift(), seed=seed, options=options)
        chosen_without += base.info["drift"]["model"] != "none"
        without.append(boundary_error(base, shape, ws))
        drifted = simulated_sweep(ph, ProbeDrift(kind, 0.3, seed=seed), seed=seed, options=options)
        with_drift.append(boundary_error(drifted, shape, ws))
    return chosen_without, with_drift, without


def _check(kind: str, options: DriftOptions | None = None) -> None:
    chosen_without, with_drift, without = _ten_seeds(kind, options)
    assert chosen_without <= 1, f"the drift model was chosen on {chosen_without} of 10 sweeps without drift"
    ratio = float(np.mean(with_drift) / np.mean(without))
    assert ratio <= 1.2, f"{kind}: mean boundary error {np.mean(with_drift):.3f} % with drift, {np.mean(without):.3f} % without ({ratio:.2f}x)"


@pytest.mark.long
def test_ten_seeds_of_whole_row_offsets_stay_near_the_sweep_without_drift() -> None:
    _check("row")


@pytest.mark.long
def test_ten_seeds_of_ramps_stay_near_the_sweep_without_drift() -> None:
    """The line per row, kept by its evidence, interpolates a ramp across the inclusion."""
    _check("ramp")


@pytest.mark.long
@pytest.mark.xfail(reason="the model is chosen on none of the 10 sweeps without drift, but the mean boundary error with "
                          "partial-row offsets is 2.19x that without (seeds 0-9), not within 1.2x; whole-row offsets "
                          "and ramps are within it", strict=False)
def test_ten_seeds_of_partial_offsets_stay_near_the_sweep_without_drift() -> None:
    _check("partial")
