"""``session run`` on a real arm: every option checked, and the confirmation asked, before any
session is stored or anything moves (one line on stderr, exit status 2)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from palpate.cli.session import session_group
from palpate.runs.store import SessionStore

LAB = ["--robot", "dvrk://PSM1", "--probe", "serial:///dev/ttyACM0", "--origin-mm=-27,-24.5,-100"]


def _err(r: Any) -> str:
    try:
        return str(r.stderr)
    except ValueError:  # click < 8.2 mixes stderr into output
        return str(r.output)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--robot", "dvrk://PSM1"], "needs the PALP probe on its port"),
        (["--robot", "dvrk://PSM1", "--probe", "/dev/ttyACM0"], "--origin-mm"),
        (["--probe", "serial:///dev/ttyACM0"], "the simulated robot reads the simulated tissue"),
        ([*LAB, "--max-force-n", "2"], "can only lower F_max (0.880 N"),
        ([*LAB, "--origin-mm", "1,2"], "three finite numbers"),
        ([*LAB, "--tumor", "disk", "--recording", "abc"], "a real arm palpates real tissue"),
        (LAB, "no terminal to confirm on; pass --yes"),
    ],
)
def test_refused_before_any_session_is_stored(tmp_path: Path, args: list[str], needle: str) -> None:
    db = tmp_path / "s.db"
    r = CliRunner().invoke(session_group, ["run", "--db", str(db), *args], input="")
    assert r.exit_code == 2, r.output
    err = _err(r)
    assert needle in err, err
    assert len([ln for ln in err.splitlines() if ln.startswith("Error")]) == 1
    assert not db.exists()  # nothing was stored


def test_a_calibration_file_is_checked_before_anything(tmp_path: Path) -> None:
    bad = tmp_path / "cal.json"
    bad.write_text("{\"not\": \"a calibration\"}")
    r = CliRunner().invoke(session_group, ["run", "--db", str(tmp_path / "s.db"), *LAB, "--calibration", str(bad), "--yes"])
    assert r.exit_code == 2 and "is not a probe calibration" in _err(r)
    r = CliRunner().invoke(session_group, ["run", "--db", str(tmp_path / "s.db"), "--calibration", str(bad)])
    assert r.exit_code == 2 and "takes no calibration file" in _err(r)
    assert not (tmp_path / "s.db").exists()


def test_a_lowered_f_max_stops_safely(tmp_path: Path) -> None:
    db = tmp_path / "s.db"
    r = CliRunner().invoke(session_group, ["run", "--db", str(db), "--id", "f", "--grid", "20", "--width-mm", "20",
                                           "--height-mm", "20", "--n-initial", "4", "--iterations", "1", "--batch-size", "3",
                                           "--max-force-n", "0.05"])
    assert r.exit_code == 2
    err = _err(r)
    # The simulated arm prints no plan (a real arm's plan: tests/robot/test_lab_run.py);
    # the fault is the one line.
    assert len(err.splitlines()) == 1 and "probe_force" in err and "F_max 0.050 N" in err, err
    with SessionStore(db, create=False, readonly=True) as store:
        info = store.info("f")
        stops = [m for _, k, m in store.events("f") if k == "safe_stop"]
    assert info.status == "interrupted" and info.reason.startswith("probe_force")
    assert len(stops) == 1 and stops[0].startswith("probe:") and "retract done" in stops[0]
    assert info.spec["limits"]["max_force"] == 0.05 and info.spec["probe"] == {"seed": 0}
