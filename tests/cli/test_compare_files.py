"""``compare --tumor FILE``: a shape file as a trial's tumor, like ``simulate``."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from palpate.cli.main import main
from palpate.errors import PalpateError
from palpate.experiments.trial import thesis_tumor

SQUARE_MM = "POLYGON ((15 8, 30 8, 30 16, 15 16, 15 8))"


def test_a_wkt_file_is_a_tumor_in_its_units(tmp_path: Path) -> None:
    f = tmp_path / "lesion.wkt"
    f.write_text(SQUARE_MM)
    assert thesis_tumor(str(f)).area == pytest.approx(120e-6)
    g = tmp_path / "lesion_cm.wkt"
    g.write_text("POLYGON ((1.5 0.8, 3 0.8, 3 1.6, 1.5 1.6, 1.5 0.8))")
    assert thesis_tumor(f"{g}#cm").area == pytest.approx(120e-6)
    j = tmp_path / "lesion.geojson"
    j.write_text('{"type": "Polygon", "coordinates": [[[15, 8], [30, 8], [30, 16], [15, 16], [15, 8]]]}')
    assert thesis_tumor(str(j)).geometry.equals(thesis_tumor(str(f)).geometry)
    assert thesis_tumor("two-disks").area > 0


def test_bad_tumor_files_fail_in_one_line(tmp_path: Path) -> None:
    out = tmp_path / "outside.wkt"
    out.write_text("POLYGON ((45 8, 60 8, 60 16, 45 16, 45 8))")
    bad = tmp_path / "bad.wkt"
    bad.write_text("POLYGON ((1 2")
    for arg in (str(tmp_path / "missing.wkt"), str(out), str(bad), "no-such-phantom"):
        with pytest.raises(PalpateError):
            thesis_tumor(arg)
        r = CliRunner().invoke(main, ["compare", "-m", "ils-ucb", "-m", "evr", "--tumor", arg, "--trials", "1",
                                      "--jobs", "1", "--out", str(tmp_path)])
        assert r.exit_code == 2, r.output
        assert len(r.output.strip().splitlines()) == 1 and not (tmp_path / "compare.md").exists()


@pytest.mark.long
def test_compare_runs_on_a_wkt_file(tmp_path: Path) -> None:
    f = tmp_path / "lesion.wkt"
    f.write_text("POLYGON ((1.5 0.8, 3 0.8, 3 1.6, 1.5 1.6, 1.5 0.8))")
    r = CliRunner().invoke(main, ["compare", "-m", "ils-ucb", "-m", "evr", "--tumor", str(f), "--units", "cm",
                                  "--noise", "0.01", "--trials", "1", "--jobs", "1", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "lesion.wkt#cm" in (tmp_path / "compare.csv").read_text()
