"""The CLI options of the method presets: --method, confident sets, compare."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from palpate.cli.main import main


@pytest.mark.long
def test_simulate_reports_confident_sets_and_stopping(tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["simulate", "--tumor", "disk", "--method", "plateau", "--iterations", "3",
                                  "--budget", "30", "--json", "--figure", str(tmp_path / "f.png")])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["n_measurements"] == 30 and "budget" in out["stopped"]
    c = out["confident"]
    assert c["delta"] == 0.05 and c["z"] > 1.9
    assert {"mean_width_mm", "max_width_mm", "inside_in_tumor", "outside_outside_tumor"} <= set(c)
    assert (tmp_path / "f.png").exists()


def test_compare_prints_paired_differences(tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["compare", "-m", "ils-ucb", "-m", "plateau", "--tumor", "disk", "--noise", "0.01",
                                  "--trials", "2", "--jobs", "1", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "paired per-seed differences against ils-ucb" in r.output
    text = (tmp_path / "paired.md").read_text()
    assert "| noise 1% | disk | plateau |" in text
    # compare writes its own files under its own title, never Table 3.1's.
    assert (tmp_path / "compare.md").read_text().startswith("# Method comparison")
    assert (tmp_path / "compare.csv").read_text().startswith("row,factor,value,tumor,method,mean")
    assert not (tmp_path / "table31.md").exists() and "Table 3.1" not in r.output


@pytest.mark.long
def test_level_fallbacks_are_counted_not_printed() -> None:
    r = CliRunner().invoke(main, ["simulate", "--tumor", "disk", "--method", "plateau", "--iterations", "3"])
    assert r.exit_code == 0, r.output
    assert "LevelFallbackWarning" not in r.output
    assert r.output.count("level-fit fallback") <= 1
    out = json.loads(CliRunner().invoke(main, ["simulate", "--tumor", "disk", "--method", "plateau", "--iterations", "3",
                                                "--json"]).stdout)
    n = out["n_level_fallback_warnings"]
    assert (f"{n} level-fit fallback" in r.output) == (n > 0)


def test_table31_rejects_unknown_methods(tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["table31", "-m", "nope", "--trials", "1", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "unknown method" in r.output
