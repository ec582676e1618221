"""``bench replay``: methods on a recording replayed as a phantom, against its raster."""

from __future__ import annotations

import math

import pytest

from palpate.bench.replay import replay_recording
from palpate.errors import ConfigError
from palpate.probe.drift import ProbeDrift
from palpate.runs.sweeps import SweptPhantom, simulated_sweep


@pytest.mark.long
def test_a_method_replayed_on_a_recording_agrees_with_its_raster() -> None:
    rec = simulated_sweep(SweptPhantom(width=30e-3, height=27e-3), ProbeDrift("row", 0.3, seed=1), seed=1)
    raster, evr = replay_recording(rec, ("evr",), iterations=4, batch_size=10, drop_rows=False)
    assert raster.method == "raster" and raster.samples == int(rec.valid.sum())
    assert evr.method == "evr" and 0 < evr.samples and evr.path_mm > 0
    assert math.isfinite(evr.hausdorff_mm) and evr.hausdorff_mm < 15.0
    assert evr.symmetric_difference_cm2 < 2.0  # of a 1.84 cm^2 disk in 8.1 cm^2
    assert evr.drift_model == rec.info["drift"]["model"]
    with pytest.raises(ConfigError, match="at least one method"):
        replay_recording(rec, ())


@pytest.mark.long
def test_bench_replay_cli_on_a_shipped_example(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json

    from click.testing import CliRunner

    from palpate.cli.bench import bench

    out = tmp_path / "replay.json"
    r = CliRunner().invoke(bench, ["replay", "example:disk", "--method", "ils-ucb", "--iterations", "3", "--no-drop-rows", "-o", str(out)])
    assert r.exit_code == 0, r.output
    rows = json.loads(out.read_text())
    assert [d["method"] for d in rows] == ["raster", "ils-ucb"] and rows[1]["samples"] > 0


@pytest.mark.long
def test_the_row_drop_names_the_row_that_moves_the_boundary_most() -> None:
    from palpate.bench.replay import _hausdorff_mm

    rec = simulated_sweep(SweptPhantom(width=30e-3, height=27e-3), ProbeDrift("row", 0.3, seed=1), seed=1)
    raster, evr = replay_recording(rec, ("evr",), iterations=1, batch_size=5, drop_rows=True)
    ws = rec.workspace()
    ref = rec.region(ws)
    moves = [_hausdorff_mm(ref, rec.without_rows([r]).region(ws)) for r in range(int(rec.rows.max() + 1))]
    assert raster.row_drop_hausdorff_mm == max(moves) and raster.row_drop_row == moves.index(max(moves))
    assert evr.row_drop_row is not None and 0 <= evr.row_drop_row < len(moves)
    assert f"(row {raster.row_drop_row})" in raster.line()
