"""Table 3.2 on the simulated dVRK: the raster, ILS-UCB, travel-aware batches with lag correction."""

from __future__ import annotations

import pytest

from palpate.experiments.table32 import Table32Config, run_table32


@pytest.mark.long
@pytest.mark.timeout(1500)
def test_ils_ucb_beats_the_raster_with_10x_fewer_points_and_less_time() -> None:
    res = run_table32(Table32Config(trials=1, seed=0))
    for tumor, (raster, raster_1mm, raster_lag, ils, travel, plateau) in res.items():
        assert raster.measurements[0] > 9000  # the thesis's raster density
        assert raster_1mm.measurements[0] == pytest.approx(1400, rel=0.05)
        assert ils.selected[0] == 216
        assert ils.mean("errors") <= raster.mean("errors"), tumor
        assert raster.mean("measurements") >= 10 * ils.mean("selected"), tumor
        assert ils.mean("time_s") < raster.mean("time_s"), tumor
        assert ils.mean("errors") < 4.0, tumor
        # Palpation time is path length at 5 mm/s (plus the servo ramps): consistent.
        assert ils.time_s[0] == pytest.approx(ils.path_m[0] / 5e-3, rel=0.05)
        # The simulated probe lags like the PALP: the corrected raster maps closer to the truth.
        assert raster_lag.errors[0] < raster.errors[0], tumor
        # Travel-aware batches: the same selected points, a shorter slide.
        assert travel.selected[0] == 216
        assert travel.time_s[0] < ils.time_s[0], tumor
        # Error against robot time: a point per batch (the initial design too once it has contrast).
        assert len(travel.curves[0]) >= 20 and travel.curves[0][-1][1] == pytest.approx(travel.errors[0])
        assert [t for t, _ in travel.curves[0]] == sorted(t for t, _ in travel.curves[0])
        # The data-driven level: the same selected points, at most the thesis rule's error in
        # at most 0.7x its robot time, and at most half the raster's error in half its time.
        assert plateau.selected[0] == 216
        assert plateau.errors[0] <= min(ils.errors[0], raster.errors[0] / 2), tumor
        assert plateau.time_s[0] <= min(0.7 * ils.time_s[0], raster.time_s[0] / 2), tumor
