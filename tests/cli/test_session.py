"""``palpate session ...`` through click's CliRunner, on real files."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from palpate.cli.session import session_group
from palpate.runs.store import SessionStore

REPO = Path(__file__).resolve().parents[2]
RECORDINGS = Path(os.environ.get("PALPATE_DVRK_RECORDINGS", REPO.parent / "shared" / "data" / "dvrk-recordings"))
SMALL = ["--grid", "30", "--width-mm", "20", "--height-mm", "20", "--area-cm2", "0.5", "--n-initial", "9", "--iterations", "3", "--batch-size", "4"]


@pytest.mark.hazard("C3")
def test_run_list_show_export_resume(tmp_path: Path) -> None:
    db = str(tmp_path / "s.db")
    r = CliRunner().invoke(session_group, ["run", "--db", db, "--id", "s1", *SMALL])
    assert r.exit_code == 0, r.output
    assert "complete" in r.output and "error" in r.output
    r = CliRunner().invoke(session_group, ["list", "--db", db, "--json"])
    assert r.exit_code == 0
    (item,) = json.loads(r.output)
    assert item["id"] == "s1" and item["status"] == "complete" and item["n"] > 50
    png = tmp_path / "s1.png"
    r = CliRunner().invoke(session_group, ["show", "s1", "--db", db, "-o", str(png)])
    assert r.exit_code == 0, r.output
    assert png.stat().st_size > 10_000
    csv = tmp_path / "s1.csv"
    r = CliRunner().invoke(session_group, ["export", "s1", "--db", db, "-o", str(csv)])
    assert r.exit_code == 0 and len(csv.read_text().splitlines()) == item["n"] + 1
    pytest.importorskip("pyarrow")
    r = CliRunner().invoke(session_group, ["export", "s1", "--db", db, "--format", "parquet", "-o", str(tmp_path / "s1.parquet")])
    assert r.exit_code == 0, r.output
    # Resuming a complete session is refused and changes nothing (C3).
    before = Path(db).read_bytes()
    r = CliRunner().invoke(session_group, ["resume", "s1", "--db", db])
    assert r.exit_code != 0 and "already complete" in r.output
    r = CliRunner().invoke(session_group, ["resume", "nope", "--db", db])
    assert r.exit_code != 0 and "no session" in r.output
    assert Path(db).read_bytes()[:100] == before[:100]


def test_raster_run_and_show(tmp_path: Path) -> None:
    db = str(tmp_path / "r.db")
    r = CliRunner().invoke(session_group, ["run", "--db", db, "--id", "r1", "--protocol", "raster", *SMALL])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(session_group, ["show", "r1", "--db", db, "-o", str(tmp_path / "r1.png")])
    assert r.exit_code == 0, r.output


@pytest.mark.hazard("C1")
def test_bad_options_fail_before_anything_is_written(tmp_path: Path) -> None:
    db = tmp_path / "bad.db"
    r = CliRunner().invoke(session_group, ["run", "--db", str(db), "--alpha", "1.5", *SMALL])
    assert r.exit_code != 0 and "alpha" in r.output
    r = CliRunner().invoke(session_group, ["run", "--db", str(db), "--depth-mm", "9", *SMALL])
    assert r.exit_code != 0 and "max_indentation" in r.output
    if db.exists():
        with SessionStore(db) as s:
            assert s.sessions() == []


@pytest.mark.hazard("L5")
def test_corrupt_log_is_refused_by_the_cli(tmp_path: Path) -> None:
    db = tmp_path / "junk.db"
    db.write_bytes(b"not a database" * 100)
    r = CliRunner().invoke(session_group, ["list", "--db", str(db)])
    assert r.exit_code != 0 and "corrupt or unsupported" in r.output
    assert db.read_bytes() == b"not a database" * 100


@pytest.mark.skipif(not (RECORDINGS / "exp1.csv").exists(), reason=f"recorded dVRK data not found at {RECORDINGS} (set PALPATE_DVRK_RECORDINGS)")
@pytest.mark.long
def test_import_a_recording_and_show_it(tmp_path: Path) -> None:
    db = str(tmp_path / "rec.db")
    r = CliRunner().invoke(session_group, ["import", str(RECORDINGS / "exp1.csv"), "--db", db])
    assert r.exit_code == 0, r.output
    sid = r.output.split()[1].rstrip(":")
    assert "10 rows" in r.output
    png = tmp_path / "exp1.png"
    r = CliRunner().invoke(session_group, ["show", sid, "--db", db, "-o", str(png)])
    assert r.exit_code == 0, r.output
    assert "boundary area" in r.output and png.stat().st_size > 10_000
    # The recording replays as the tissue of a simulated adaptive session.
    r = CliRunner().invoke(session_group, ["run", "--db", db, "--id", "onrec", "--recording", sid, "--width-mm", "50", "--height-mm", "25", "--grid", "40", "--n-initial", "9", "--iterations", "2", "--batch-size", "5"])
    assert r.exit_code == 0, r.output


def test_session_run_takes_the_shared_options_and_export_names_its_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    db = str(tmp_path / "o.db")
    r = CliRunner().invoke(session_group, ["run", "--db", db, "--id", "o1", *SMALL, "--algorithm", "evr", "--lengthscale", "3",
                                           "--set", "gamma=0.4"])
    assert r.exit_code == 0, r.output
    with SessionStore(tmp_path / "o.db", create=False, readonly=True) as store:
        session = store.info("o1").spec["session"]
    assert session["algorithm"] == "evr" and session["gamma"] == 0.4 and session["model"]["lengthscale"] == pytest.approx(3e-3)
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(session_group, ["export", "o1", "--db", db])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "o1.csv").exists()
