"""A real full disk under a session log (requirements L3, L5).

The log lives on a small tmpfs mounted in a user and mount namespace (``unshare -rm``);
the file system is filled by a filler file while the log is written, the space is freed,
and new processes reopen the log and finish the session. Nothing outside palpate touches
the log in between (no ``sqlite3`` checkpoint). Skipped, with the reason, where
namespaces or tmpfs mounts are not allowed. The driver is tests/runs/full_disk.py.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from palpate.runs.runner import replay
from palpate.runs.store import SessionStore

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))
from full_disk import make_row  # noqa: E402

SPEC = [
    "--grid", "30", "--width-mm", "20", "--height-mm", "20", "--area-cm2", "0.5",
    "--n-initial", "9", "--iterations", "6", "--batch-size", "4", "--seed", "3",
]  # fmt: skip  (the kill -9 tests' session)


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO / "src"), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def _namespace_or_skip(tmp_path: Path) -> None:
    """Skip unless a tmpfs can be mounted in a user and mount namespace here."""
    if shutil.which("unshare") is None:
        pytest.skip("no unshare(1) (util-linux): cannot mount a small file system for the full-disk test")
    d = tmp_path / "probe-mount"
    d.mkdir()
    p = subprocess.run(["unshare", "-rm", "mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)], capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"mounting a tmpfs in a user+mount namespace is not allowed here: {p.stderr.strip()[:200]}")


def _drive(tmp_path: Path, *args: str, timeout: float) -> dict:  # type: ignore[type-arg]
    p = subprocess.run(["unshare", "-rm", sys.executable, str(HERE / "full_disk.py"), args[0], str(tmp_path), *args[1:]],
                       capture_output=True, text=True, env=_env(), timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert "error" not in out, out["error"]
    return out  # type: ignore[no-any-return]


@pytest.mark.hazard("L3", "L5")
@pytest.mark.timeout(120)
def test_a_log_whose_checkpoint_a_full_disk_cut_short_reopens_in_a_new_process_with_every_row(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    """The fast variant: a writer appends 300 rows (no automatic checkpoint: the WAL holds
    them), the disk is filled, the next append fails and the writer's closing checkpoint
    is cut short by ENOSPC (the main file alone is then not readable); the space is freed
    and a new process opens the log, finds every acknowledged row, and appends the rest."""
    _namespace_or_skip(tmp_path)
    total, fill_at = 420, 300
    out = _drive(tmp_path, "store", "2m", str(total), str(fill_at), timeout=110)
    first, second = out["first"], out["second"]
    assert first["acked"] == list(range(fill_at))
    assert first["errors"] and "full" in first["errors"][0]  # the disk really filled
    assert out["rc2"] == 0 and not second["errors"], second
    assert not _main_file_alone_readable(tmp_path / "full.db"), "the scenario did not cut a checkpoint short"
    # The log as the full disk left it opens (read-only) and holds every acknowledged row.
    with SessionStore.open_readonly(tmp_path / "full.db") as full:
        kept = {r.seq for r in full.rows("fd")}
        assert not full.tampered
    lost = len(set(first["acked"]) - kept)
    reliability.record("durability", "full_disk_acked_lost", lost, of=len(first["acked"]), cls="store")
    assert lost == 0
    with SessionStore.open_readonly(tmp_path / "final.db") as final:
        rows = final.rows("fd")
        assert final.integrity_check() == "ok" and not final.tampered
    equal = rows == [make_row(i) for i in range(total)]
    reliability.record("durability", "full_disk_resumes_equal", int(equal), of=1, cls="store")
    assert equal


@pytest.mark.long
@pytest.mark.hazard("L2", "L3", "L5")
@pytest.mark.timeout(300)
def test_a_session_run_stopped_by_a_full_disk_resumes_in_a_new_process_bit_identical(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    """``palpate session run`` on a 4 MB tmpfs, filled at the 40th acknowledgement: the
    run stops (exit 2, one line); the space is freed; ``session list`` (a new process)
    shows it ``interrupted``; ``session resume`` finishes it, and the session equals an
    uninterrupted run of the same spec: every row but the robot clock ``t``, bit for
    bit, and the replayed GP's mean."""
    _namespace_or_skip(tmp_path)
    ref = subprocess.run([sys.executable, "-m", "palpate.cli.session", "run", "--db", str(tmp_path / "ref.db"), "--id", "ref", *SPEC],
                         capture_output=True, text=True, env=_env())
    assert ref.returncode == 0, ref.stderr
    out = _drive(tmp_path, "cli", "4m", "40", *SPEC, timeout=280)
    assert out["rc"] == 2 and out["stderr"].count("\n") <= 1 and "full" in out["stderr"], out["stderr"]
    # The child commits on while the filler grows: a sample or two may be acknowledged
    # between the 40th and the disk being full; each acknowledged one must be kept.
    assert len(out["acked"]) >= 40
    assert out["list_rc"] == 0, out["list_err"]
    listed = json.loads(out["list"])
    assert [(i["id"], i["status"]) for i in listed] == [("fd", "interrupted")]
    assert out["resume_rc"] == 0, out["resume_err"]
    with SessionStore.open_readonly(tmp_path / "ref.db") as r, SessionStore.open_readonly(tmp_path / "final.db") as f:
        want = [(*x.as_tuple()[:1], *x.as_tuple()[2:]) for x in r.rows("ref")]
        got_rows = f.rows("fd")
        got = [(*x.as_tuple()[:1], *x.as_tuple()[2:]) for x in got_rows]
        lost = len(set(out["acked"]) - {x.seq for x in got_rows})
        equal = got == want and np.array_equal(replay(r, "ref").gp.grid_mean, replay(f, "fd").gp.grid_mean)
        assert f.info("fd").status == "complete"
        ts = [x.t for x in got_rows]
        assert all(b >= a for a, b in zip(ts, ts[1:], strict=False)), "t must not go backwards across the resume"
    reliability.record("durability", "full_disk_acked_lost", lost, of=len(out["acked"]), cls="session run")
    reliability.record("durability", "full_disk_resumes_equal", int(equal), of=1, cls="session run")
    assert lost == 0
    assert equal



def _main_file_alone_readable(log: Path) -> bool:
    """Whether the main file of ``log``, without its -wal, is a readable database."""
    main_only = log.with_name("main-only.db")
    shutil.copy(log, main_only)
    con = sqlite3.connect(f"file:{main_only}?mode=ro&immutable=1", uri=True)
    try:
        con.execute("SELECT COUNT(*) FROM measurements").fetchone()
        return [r[0] for r in con.execute("PRAGMA quick_check").fetchall()] == ["ok"]
    except sqlite3.DatabaseError:
        return False
    finally:
        con.close()
