"""Every script in examples/ runs to completion, and the example files the README's tour
uses (examples/tumor.wkt, examples/sweep.toml) run through the command line."""

import json
import runpy
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from palpate.cli.main import main

ROOT = Path(__file__).resolve().parents[1] / "examples"
EXAMPLES = sorted(ROOT.glob("*.py"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_runs(path, monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(path)])
    runpy.run_path(str(path), run_name="__main__")
    assert capsys.readouterr().out.strip()


def test_simulate_the_example_tumor():
    r = CliRunner().invoke(main, ["simulate", "--tumor", str(ROOT / "tumor.wkt"), "--width", "50", "--height", "25",
                                  "--iterations", "2", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    # 25, then the coverage batches of the default method (at most 2 x 10)
    assert 25 <= out["n_measurements"] <= 45 and 0 < out["metrics"]["true_area_mm2"] < 50 * 25


def test_sweep_the_example_config(tmp_path):
    r = CliRunner().invoke(main, ["sweep", str(ROOT / "sweep.toml"), "--jobs", "1", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "4 trials" in r.output
    assert len((tmp_path / "sweep.jsonl").read_text().splitlines()) == 4
