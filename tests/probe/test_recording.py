"""Probe recordings and the dVRK sweep format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palpate.errors import DataError
from palpate.probe.calibration import Calibration
from palpate.probe.recording import (
    RecordingWriter,
    is_dvrk_sweep,
    read_dvrk_sweep,
    read_recording,
)
from palpate.probe.simulated import SimulatedPalp, SimulatedProbe


def test_recording_round_trip(tmp_path: Path, calibration: Calibration) -> None:
    f = tmp_path / "rec.csv"
    with SimulatedProbe(SimulatedPalp(rng=0), calibration=calibration, realtime=False) as probe:
        blocks = [probe.read(), probe.read()]
    with RecordingWriter(f, metadata={"url": "sim://", "firmware": "1.2.0"}) as w:
        for b in blocks:
            w.write(b)
    rec = read_recording(f)
    assert rec.metadata["url"] == "sim://" and len(rec) == 600
    np.testing.assert_array_equal(rec.columns["seq"], np.concatenate([b.seq for b in blocks]))
    np.testing.assert_array_equal(
        rec.columns["deflection_m"], np.concatenate([b.deflection_m for b in blocks])
    )


def test_recording_errors(tmp_path: Path) -> None:
    f = tmp_path / "x.csv"
    f.write_text("# format: palpate.probe.recording\n# version: 1\nseq,t_s\n1,2\n")
    with pytest.raises(DataError, match="missing columns"):
        read_recording(f)
    f.write_text("a,b\n1,2\n")
    with pytest.raises(DataError, match="not a palpate probe recording"):
        read_recording(f)


def test_dvrk_sweep_reader(dvrk_sweeps: tuple[Path, Path], tmp_path: Path) -> None:
    s = read_dvrk_sweep(dvrk_sweeps[0])
    assert is_dvrk_sweep(dvrk_sweeps[0])
    assert s.position_m.shape == (len(s), 3) and s.rotation.shape == (len(s), 3, 3)
    assert 6000 < np.median(s.value) < 12000
    bad = tmp_path / "bad.csv"
    lines = dvrk_sweeps[0].read_text().splitlines()[:5]
    lines[3] = lines[3].replace(lines[3].split(",")[0], "nan", 1)
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="row 3"):
        read_dvrk_sweep(bad)
