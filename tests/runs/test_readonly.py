"""A session log on read-only storage (requirement L5): a read-only tmpfs, mounted in a
user and mount namespace, so that even root cannot write it. ``list`` and ``export`` open
the log read-only with a note that says so, ``resume`` refuses with a message that says
the log is read-only; nothing says "corrupt". Skipped, with the reason, where namespaces
or tmpfs mounts are not allowed."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from palpate.runs.store import MeasurementRow, SessionStore

REPO = Path(__file__).resolve().parents[2]

MOUNT = """
set -e
mount -t tmpfs -o size=4m tmpfs "$1/m"
cp -r "$1/logs/." "$1/m/"
mount -o remount,ro "$1/m"
cd "$1"
shift
"""

SCRIPT = MOUNT + """
for case in "$@"; do
  db="m/$case/log.db"
  echo "== $case"
  "$PY" -m palpate.cli.session list --db "$db" --json > "out/$case.list" 2> "out/$case.list.err" || echo "list $?" >> "out/$case.rc"
  "$PY" -m palpate.cli.session export s0 --db "$db" -o "out/$case.csv" > /dev/null 2> "out/$case.export.err" || echo "export $?" >> "out/$case.rc"
  "$PY" -m palpate.cli.session resume s0 --db "$db" > /dev/null 2> "out/$case.resume.err" || echo "resume $?" >> "out/$case.rc"
  touch "out/$case.rc"
done
"""


def _row(i: int) -> MeasurementRow:
    return MeasurementRow(i, 0.01 * i, 0.1, 0.2, -0.1, 1e-4 * i, 2e-3, 3e-3, 0.5, None, 1e-4, 1e-4 * i, 2e-3, 0, 0, -1, True)


def _logs(root: Path) -> None:
    """``clean``: closed cleanly, copied without -wal/-shm; ``crashed``: a writer killed
    with its commits in the -wal, copied with -wal, -shm and journal."""
    clean = root / "clean"
    clean.mkdir(parents=True)
    with SessionStore(clean / "log.db") as s:
        s.create_session("raster", {}, session_id="s0")
        s.acquire("s0")
        s.append_many("s0", [_row(i) for i in range(30)])
    for p in clean.iterdir():
        if not p.name.endswith("log.db"):
            p.unlink()  # a bare copy: the main file alone
    crashed = root / "crashed"
    crashed.mkdir()
    code = (
        "import os, sys; sys.path.insert(0, sys.argv[2]); from test_readonly import _row; from palpate.runs.store import SessionStore\n"
        "s = SessionStore(sys.argv[1]); s.create_session('raster', {}, session_id='s0'); s.acquire('s0')\n"
        "s.db.execute('PRAGMA wal_autocheckpoint=0')\n"
        "[s.append('s0', _row(i)) for i in range(30)]\nos.kill(os.getpid(), 9)"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    p = subprocess.run([sys.executable, "-c", code, str(crashed / "log.db"), str(Path(__file__).parent)], env=env, capture_output=True, text=True)
    assert p.returncode == -9, p.stderr
    assert (crashed / "log.db-wal").stat().st_size > 0


API = MOUNT + """
"$PY" - "$@" <<'END'
import json, sys
from palpate.errors import StoreError
from palpate.runs.store import SessionStore
out = {}
for case in sys.argv[1:]:
    db = f"m/{case}/log.db"
    with SessionStore.open_readonly(db) as s:
        n = s.export_csv("s0", f"out/{case}.csv")
        notes = s.notes
    try:
        SessionStore(db)
        refused = ""
    except StoreError as exc:
        refused = str(exc)
    out[case] = {"n": n, "notes": notes, "refused": refused}
print(json.dumps(out))
END
"""


@pytest.mark.hazard("L5")
@pytest.mark.timeout(120)
def test_the_store_opens_a_log_on_read_only_storage_read_only(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    """The fast variant, through the store's API in one process."""
    cases = ["clean", "crashed"]
    p = _run_on_read_only_copies(tmp_path, API, cases, timeout=110)
    got = json.loads(p.stdout.strip().splitlines()[-1])
    opened = 0
    for case in cases:
        g = got[case]
        assert g["n"] == 30 and len((tmp_path / "out" / f"{case}.csv").read_text().splitlines()) == 31
        assert any("read-only storage" in n for n in g["notes"]), g
        assert "read-only storage" in g["refused"] and "corrupt" not in g["refused"]
        opened += 1
    reliability.record("log_integrity", "readonly_opened", opened, of=len(cases), cls="store")


def _run_on_read_only_copies(tmp_path: Path, script: str, cases: list[str], *, timeout: float) -> subprocess.CompletedProcess[str]:
    """Write the logs of ``cases`` and run the shell ``script`` on their read-only copies in
    a user and mount namespace (skipped where that is not allowed); it must exit 0."""
    _mount_or_skip(tmp_path)
    _logs(tmp_path / "logs")
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "PY": sys.executable, "OPENBLAS_NUM_THREADS": "1"}
    p = subprocess.run(["unshare", "-rm", "sh", "-c", script, "sh", str(tmp_path), *cases], env=env, capture_output=True, text=True,
                       timeout=timeout)
    assert p.returncode == 0, p.stderr
    return p


def _mount_or_skip(tmp_path: Path) -> None:
    if shutil.which("unshare") is None:
        pytest.skip("no unshare(1) (util-linux): cannot mount a read-only file system")
    (tmp_path / "m").mkdir()
    (tmp_path / "out").mkdir()
    probe = subprocess.run(["unshare", "-rm", "mount", "-t", "tmpfs", "-o", "size=64k,ro", "tmpfs", str(tmp_path / "m")],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"mounting a tmpfs in a user+mount namespace is not allowed here: {probe.stderr.strip()[:200]}")


@pytest.mark.long
@pytest.mark.hazard("L5")
@pytest.mark.timeout(300)
def test_a_log_on_read_only_storage_opens_read_only_and_says_so(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    """``session list``, ``export`` and ``resume`` on the read-only copies."""
    cases = ["clean", "crashed"]
    _run_on_read_only_copies(tmp_path, SCRIPT, cases, timeout=170)
    out = tmp_path / "out"
    opened = 0
    for case in cases:
        rc = (out / f"{case}.rc").read_text().split()
        assert rc == ["resume", "2"], (case, rc, (out / f"{case}.list.err").read_text())
        listed = json.loads((out / f"{case}.list").read_text())
        assert [(i["id"], i["n"], i["integrity"]) for i in listed] == [("s0", 30, "ok")]
        assert "read-only storage" in (out / f"{case}.list.err").read_text()
        rows = list(csv.reader((out / f"{case}.csv").open()))
        assert len(rows) == 31
        resume_err = (out / f"{case}.resume.err").read_text()
        assert "read-only storage" in resume_err and "corrupt" not in resume_err and len(resume_err.strip().splitlines()) == 1
        errs = "".join((out / f"{case}.{k}.err").read_text() for k in ("list", "export", "resume"))
        assert "corrupt" not in errs
        opened += 1
    reliability.record("log_integrity", "readonly_opened", opened, of=len(cases), cls="command line")
