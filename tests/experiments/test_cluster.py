"""Sweeps: JSON-lines streaming and resume, configs, and a real local Dask cluster."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from palpate.errors import ConfigError, DataError
from palpate.experiments import sweep as sweep_mod
from palpate.experiments.cluster import (
    ResultsFile,
    load_sweep_config,
    result_from_dict,
    result_to_dict,
    run_sweep,
    spec_key,
    specs_from_config,
)
from palpate.experiments.protocols import TABLE31_ROWS
from palpate.experiments.table31 import run_table31
from palpate.experiments.trial import TrialSpec
from palpate.gpas import SessionConfig

SMALL = TrialSpec(config=SessionConfig(iterations=1, batch_size=5, n_initial=5), noise=0.05)


def test_result_round_trip_is_exact() -> None:
    r = run_sweep([SMALL.with_(seed=3)])[0]
    back = result_from_dict(json.loads(json.dumps(result_to_dict(r))))
    assert back == r
    assert spec_key(back.spec) == spec_key(r.spec)
    assert spec_key(SMALL.with_(seed=4)) != spec_key(SMALL.with_(seed=3))


def test_interrupted_sweep_resumes_without_redoing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    specs = [SMALL.with_(seed=s) for s in range(5)]
    path = tmp_path / "r.jsonl"
    first = run_sweep(specs[:3], results_path=path)
    # A kill mid-write leaves a torn last line: it is ignored and that trial reruns.
    with path.open("a") as fh:
        fh.write('{"key": "abc", "spec": {"tumor"')
    ran: list[int] = []
    real = sweep_mod.run_one_single_threaded

    def counting(spec: TrialSpec):  # type: ignore[no-untyped-def]
        ran.append(spec.seed)
        return real(spec)

    monkeypatch.setattr(sweep_mod, "run_one_single_threaded", counting)
    seen: list[int] = []
    all_ = run_sweep(specs, results_path=path, on_result=lambda i, r: seen.append(i))
    assert sorted(ran) == [3, 4]
    assert sorted(seen) == [0, 1, 2, 3, 4]
    assert all_[:3] == first
    assert len(ResultsFile(path).load()) == 5
    # The torn fragment was cut off: every line is one complete record.
    lines = path.read_text().splitlines()
    assert len(lines) == 5 and all(json.loads(ln)["key"] for ln in lines)


def test_corrupt_line_in_the_middle_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    run_sweep([SMALL], results_path=path)
    text = path.read_text()
    path.write_text("not json\n" + text)
    with pytest.raises(DataError, match=r"r\.jsonl:1"):
        ResultsFile(path).load()


def test_grid_config_and_list_config(tmp_path: Path) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text('repeats = 2\nseed = 7\n[base]\niterations = 1\n[grid]\nnoise = [0.01, 0.05]\nalgorithm = ["evr", "ils-ucb"]\n')
    specs = load_sweep_config(toml)
    assert len(specs) == 8
    assert {s.config.iterations for s in specs} == {1}
    assert {s.config.algorithm for s in specs} == {"evr", "ils-ucb"}
    # Common random numbers: repeat r has one seed across every combination.
    assert len({s.seed for s in specs}) == 2
    js = tmp_path / "s.json"
    js.write_text(json.dumps([{"seed": 1, "noise": 0.1}, {"seed": 2, "tumor": "disk"}]))
    specs = load_sweep_config(js)
    assert [s.seed for s in specs] == [1, 2] and specs[1].tumor == "disk"
    with pytest.raises(ConfigError, match="unknown trial field"):
        specs_from_config({"trials": [{"sede": 1}]})
    with pytest.raises(ConfigError, match="unknown sweep key"):
        specs_from_config({"grd": {}})
    with pytest.raises(ConfigError, match="seed"):
        specs_from_config({"grid": {"seed": [1, 2]}})
    # A grid over methods (each its preset) and dotted config keys.
    specs = specs_from_config({"base": {"iterations": 1, "model.lengthscale": 3e-3}, "grid": {"method": ["ils-ucb", "plateau"]}})
    assert [s.method for s in specs] == ["ils-ucb", "plateau"]
    assert specs[0].config.model.lengthscale == 3e-3 and specs[1].config.level.rule == "plateau"
    assert specs[1].config.model.lengthscale == 3e-3 and specs[1].config.iterations == 1


@pytest.mark.long
def test_local_dask_cluster_reproduces_the_local_table(tmp_path: Path) -> None:
    """A real LocalCluster (2 worker processes on 127.0.0.1) gives the local results bit for bit."""
    distributed = pytest.importorskip("distributed", reason="needs the [cluster] extra: dask[distributed]")
    kw = dict(trials=1, seed=5, rows=TABLE31_ROWS[:2], template=SessionConfig(iterations=2))
    local = run_table31(jobs=1, **kw)  # type: ignore[arg-type]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = run_table31(scheduler=cluster.scheduler_address, results_path=tmp_path / "t.jsonl", **kw)  # type: ignore[arg-type]
    assert remote.errors == local.errors
    assert remote.markdown() == local.markdown()
    assert len(ResultsFile(tmp_path / "t.jsonl").load()) == 12


def test_unreachable_scheduler_is_a_clear_error() -> None:
    pytest.importorskip("distributed")
    with pytest.raises(ConfigError, match="Dask scheduler"):
        run_sweep([SMALL], scheduler="tcp://127.0.0.1:9", connect_timeout=2.0)
