"""The filter lag on the real dVRK forward/backward sweeps ($PALPATE_DVRK_RECORDINGS)."""

from __future__ import annotations

from pathlib import Path

import pytest

from palpate.probe.characterize import sweep_lag
from palpate.probe.recording import read_dvrk_sweep


def test_the_real_sweeps_edges_agree_once_the_lag_is_removed(dvrk_sweeps: tuple[Path, Path]) -> None:
    lag = sweep_lag([read_dvrk_sweep(p) for p in dvrk_sweeps])
    p = lag.passes
    # The lag is about a millimetre along the sweeps; the edges of the inclusion in the two
    # directions are then more than a millimetre apart (twice the lag) ...
    assert 0.3e-3 < p.distance_m < 1.5e-3
    assert p.edges_before > 0.8e-3
    # ... and agree within 0.15 mm once each pass is moved back by the lag its edges show.
    assert p.edges_after_edge <= 0.15e-3
    # The cross-correlation and the edges agree on the order of the lag.
    assert 0.4 < p.edge_distance_m / p.distance_m < 1.0
    assert lag.samples == pytest.approx(p.distance_m / lag.step_m)
    # The estimate is the edges' lag; the whole profile's cross-correlation is pulled away
    # from it by the profile's shape away from the edges: restricted to 1 mm around the
    # edges it lies between the two.
    assert lag.lag_m == p.edge_distance_m
    assert lag.windowed is not None
    assert p.edge_distance_m < lag.windowed.distance_m < p.distance_m
