import json

import pytest
from click.testing import CliRunner

from palpate.cli.main import main


@pytest.fixture
def runner():
    return CliRunner()


def test_help_lists_the_commands(runner):
    r = runner.invoke(main, ["--help"])
    assert r.exit_code == 0
    for cmd in ("demo", "simulate", "table31", "convergence"):
        assert cmd in r.output


def test_demo_prints_errors_and_writes_a_figure(runner, tmp_path):
    r = runner.invoke(main, ["demo", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert r.output.count("boundary error") >= 11
    assert "seed 0" in r.output
    png = tmp_path / "demo.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_json_with_a_wkt_tumor(runner, tmp_path):
    wkt = tmp_path / "t.wkt"
    wkt.write_text("POLYGON ((15 8, 30 8, 30 16, 15 16, 15 8))")
    r = runner.invoke(main, ["simulate", "--tumor", str(wkt), "--width", "50", "--height", "25", "--iterations", "3", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    # the default method adds coverage batches while a 3 mm tumor could still hide (at most 2 x 10)
    extra = out["n_measurements"] - 35
    assert 0 <= extra <= 20 and out["history"][-1]["n_measurements"] == out["n_measurements"]
    assert out["metrics"]["true_area_mm2"] == pytest.approx(120.0)
    assert out["regions"]["count"] >= 1 and len(out["regions"]["areas_mm2"]) == out["regions"]["count"]
    assert out["hidden_tumor"]["min_radius_mm"] == 3.0 and 0.0 <= out["hidden_tumor"]["probability"] <= 1.0
    coverage_batches = len(out["history"]) - 4  # after the initial design and 3 iterations
    assert 0 <= coverage_batches <= 2 and (coverage_batches == 0) == (extra == 0)
    assert out["hidden_tumor"]["probability"] <= 0.05 or coverage_batches == 2
    assert out["tilt"] is None  # no drift without a bias


def test_simulate_with_the_real_phantom_mask(runner, recordings):
    r = runner.invoke(main, ["simulate", "--tumor", str(recordings / "horseshoe_ground_truth.png"), "--iterations", "2", "--json"])
    assert r.exit_code == 0, r.output
    assert 25 <= json.loads(r.output)["n_measurements"] <= 45  # 25, plus coverage batches


@pytest.mark.parametrize(
    "args, msg",
    [
        (["simulate", "--noise", "-0.1"], "--noise"),
        (["simulate", "--tumor", "nowhere.wkt"], "existing file"),
        (["simulate", "--gamma", "2"], "gamma"),
        (["simulate", "--algorithm", "ei"], "algorithm"),
    ],
)
@pytest.mark.hazard("C1")
def test_bad_arguments_fail_clearly(runner, args, msg):
    r = runner.invoke(main, args)
    assert r.exit_code == 2
    assert msg in r.output


def test_wkt_without_workspace_says_what_to_give(runner, tmp_path):
    wkt = tmp_path / "t.wkt"
    wkt.write_text("POLYGON ((15 8, 30 8, 30 16, 15 16, 15 8))")
    r = runner.invoke(main, ["simulate", "--tumor", str(wkt)])
    assert r.exit_code == 2 and "--width and --height" in r.output


@pytest.mark.hazard("C1")
def test_tumor_outside_the_workspace_fails_clearly(runner, tmp_path):
    wkt = tmp_path / "t.wkt"
    wkt.write_text("POLYGON ((45 8, 60 8, 60 16, 45 16, 45 8))")
    r = runner.invoke(main, ["simulate", "--tumor", str(wkt), "--width", "50", "--height", "25"])
    assert r.exit_code == 2 and "not inside the workspace" in r.output
