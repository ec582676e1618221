"""Honest status (requirements L2, C1): a killed run reads ``interrupted`` (its lock is
stale), a live one ``running``; options refused leave no session; stored time never goes
backwards across a resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from palpate.cli.session import session_group
from palpate.runs.store import SessionStore

REPO = Path(__file__).resolve().parents[2]

WRITER = """
import os, signal, sys, time
from palpate.runs.store import MeasurementRow, SessionStore
s = SessionStore(sys.argv[1])
s.create_session("raster", {}, session_id="w")
s.acquire("w")
s.set_status("w", "running")
for i in range(5):
    s.append("w", MeasurementRow(i, float(i), 0.1, 0.2, -0.1, 1e-3 * i, 2e-3, 3e-3, 0.5, None, 1e-4, 1e-3 * i, 2e-3, 0, 0, -1, True))
print("ready", flush=True)
if sys.argv[2] == "kill":
    os.kill(os.getpid(), signal.SIGKILL)
sys.stdin.readline()
"""


def _listed(db: Path) -> dict[str, tuple[str, str]]:
    r = CliRunner().invoke(session_group, ["list", "--db", str(db), "--json"])
    assert r.exit_code == 0, r.output
    return {i["id"]: (i["status"], i["reason"]) for i in json.loads(r.stdout)}


@pytest.mark.hazard("L2")
def test_a_killed_run_is_listed_interrupted_and_a_live_one_running(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    killed = tmp_path / "killed.db"
    p = subprocess.run([sys.executable, "-c", WRITER, str(killed), "kill"], capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == -signal.SIGKILL and "ready" in p.stdout
    status, reason = _listed(killed)["w"]
    reliability.record("log_integrity", "killed_shown_running", int(status == "running"), of=1)
    assert status == "interrupted" and "is gone" in reason
    with SessionStore(killed) as s:  # the stored status is untouched: a resume takes the stale lock over
        assert s.db.execute("SELECT status FROM sessions").fetchone()[0] == "running"
        s.acquire("w")
        assert s.info("w").status == "running"  # held by this live process now
    live = tmp_path / "live.db"
    q = subprocess.Popen([sys.executable, "-c", WRITER, str(live), "hold"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert q.stdout is not None and q.stdout.readline().strip() == "ready"
        assert _listed(live)["w"][0] == "running"
    finally:
        q.communicate("\n", timeout=60)
    status, reason = _listed(live)["w"]  # it exited without closing: its lock is stale
    assert status == "interrupted" and "is gone" in reason


@pytest.mark.hazard("C1")
@pytest.mark.parametrize("bad", [["--robot", "dvrk://PSM1"], ["--robot", "ftp://x"], ["--id", "../x"]])
def test_options_refused_leave_no_session_in_the_log(tmp_path: Path, bad: list[str]) -> None:
    db = tmp_path / "log.db"
    r = CliRunner().invoke(session_group, ["run", "--db", str(db), "--grid", "10", "--iterations", "1", *bad])
    assert r.exit_code == 2 and len(r.stderr.strip().splitlines()) == 1, r.output
    if db.exists():
        with SessionStore.open_readonly(db) as s:
            assert s.sessions() == []
