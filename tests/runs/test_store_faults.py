"""The session log under write failures (requirement L3) and lost or swapped WALs (L5).

Every failure here is a real one, produced under SQLite on real files, no mock:

* disk full: ``PRAGMA max_page_count`` (SQLite's own "database or disk is full"), and a
  kernel ``ENOSPC``: the connection's ``-wal`` descriptor replaced by ``/dev/full``
  after a checkpoint, so every WAL write fails in the kernel;
* I/O error: the ``-wal`` descriptor replaced by a read-only descriptor of the same file
  (reads work, writes fail with EBADF: SQLite's "disk I/O error");
* a read-only log: ``PRAGMA query_only`` ("attempt to write a readonly database"; the
  tests run as root here, so a ``chmod`` would not stop the writes);
* L5: writer processes killed with SIGKILL leave un-checkpointed commits in their
  ``-wal``, which is then deleted or swapped for another log's.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from palpate.errors import StoreError
from palpate.runs.store import MeasurementRow, SessionStore

REPO = Path(__file__).resolve().parents[2]


def row(seq: int, value: float = 1.0) -> MeasurementRow:
    return MeasurementRow(seq, float(seq), 0.1, 0.2, -0.1, 1e-3 * seq, 2e-3, 3e-3, value, None, 1e-4, 1e-3 * seq, 2e-3, 1, 1, -1, True)


@contextlib.contextmanager
def wal_descriptor_replaced(store: SessionStore, target: str | None) -> Iterator[None]:
    """Replace this process's descriptor(s) of ``store``'s ``-wal`` with ``target``
    opened (``/dev/full``), or with a read-only descriptor of the WAL itself (None),
    for the ``with`` block; the real descriptor is put back after it."""
    wal = os.path.realpath(str(store.path) + "-wal")
    fds = [int(f) for f in os.listdir("/proc/self/fd") if os.path.realpath(f"/proc/self/fd/{f}") == wal]
    assert fds, "the store has no open -wal"
    saved = [os.dup(fd) for fd in fds]
    bad = os.open(target, os.O_RDWR) if target else os.open(wal, os.O_RDONLY)
    try:
        for fd in fds:
            os.dup2(bad, fd)
        yield
    finally:
        for fd, keep in zip(fds, saved, strict=True):
            os.dup2(keep, fd)
            os.close(keep)
        os.close(bad)


def _fill(store: SessionStore, sid: str, start: int, n: int) -> tuple[list[int], list[int], list[str]]:
    """Append rows start..start+n-1 one by one: (acknowledged, not acknowledged, errors)."""
    acked, failed, errors = [], [], []
    for i in range(start, start + n):
        try:
            store.append(sid, row(i))
            acked.append(i)
        except StoreError as exc:
            failed.append(i)
            errors.append(str(exc))
    return acked, failed, errors


@pytest.mark.parametrize("fault", ["max_page_count", "enospc", "eio", "readonly"])
def test_a_log_that_cannot_be_written_holds_the_samples_and_flushes_them_when_it_clears(tmp_path: Path, fault: str) -> None:
    s = SessionStore(tmp_path / "log.db")
    sid = s.create_session("raster", {})
    s.acquire(sid)
    acked, failed, _ = _fill(s, sid, 0, 20)
    assert failed == []
    s.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")  # (for /dev/full: nothing left to read from the WAL)
    expect = {"max_page_count": "full", "enospc": "full", "eio": "I/O error", "readonly": "readonly"}[fault]
    with contextlib.ExitStack() as stack:
        if fault == "max_page_count":
            pages = s.db.execute("PRAGMA page_count").fetchone()[0]
            s.db.execute(f"PRAGMA max_page_count = {pages}")
        elif fault == "enospc":
            stack.enter_context(wal_descriptor_replaced(s, "/dev/full"))
        elif fault == "eio":
            stack.enter_context(wal_descriptor_replaced(s, None))
        else:
            s.db.execute("PRAGMA query_only = ON")
        a2, failed, errors = _fill(s, sid, 20, 30)
        assert a2 == [] if fault != "max_page_count" else len(a2) < 30
        acked += a2
        # The first failure names the SQLite error; the rows after it wait behind it.
        assert failed and expect in errors[0] and "held in memory" in errors[0]
        assert all("wait behind them" in e for e in errors[1:])
        assert s.buffer.pending == len(failed) and s.buffer.refused == 0
        with pytest.raises(StoreError, match="still held"):
            s.flush()  # not cleared yet: still held, still not acknowledged
        if fault == "max_page_count":
            s.db.execute(f"PRAGMA max_page_count = {pages + 10_000}")
        elif fault == "readonly":
            s.db.execute("PRAGMA query_only = OFF")
    # Cleared: an explicit flush writes what was held, in order.
    assert [q for _, q in s.flush()] == failed
    assert [r.seq for r in s.rows(sid)] == acked + failed == list(range(50))
    b = s.buffer
    assert (b.pending, b.held, b.flushed, b.refused) == (0, len(failed), len(failed), 0) and b.failures >= 2
    assert s.integrity_check() == "ok"
    s.close()
    with SessionStore.open_readonly(tmp_path / "log.db") as ro:
        assert [r.seq for r in ro.rows(sid)] == list(range(50))


def test_the_buffer_is_bounded_and_refuses_loudly_past_its_bound(tmp_path: Path) -> None:
    s = SessionStore(tmp_path / "log.db", max_pending=25)
    sid = s.create_session("raster", {})
    s.acquire(sid)
    s.db.execute("PRAGMA query_only = ON")
    acked, failed, errors = _fill(s, sid, 0, 40)
    assert acked == [] and len(failed) == 40
    assert s.buffer.pending == 25 and s.buffer.refused == 15
    assert all("REFUSED" in e and "not stored anywhere" in e for e in errors[25:])
    s.db.execute("PRAGMA query_only = OFF")
    assert [q for _, q in s.flush()] == list(range(25))
    # Silent drops = 0: every row was acknowledged later (flushed) or refused to its caller.
    assert s.buffer.flushed + s.buffer.refused == 40
    s.close()


def test_closing_with_rows_it_cannot_write_says_so(tmp_path: Path) -> None:
    s = SessionStore(tmp_path / "log.db")
    sid = s.create_session("raster", {})
    s.acquire(sid)
    _fill(s, sid, 0, 5)
    s.db.execute("PRAGMA query_only = ON")
    _fill(s, sid, 5, 3)
    s.db.execute("PRAGMA query_only = OFF")  # the log could take them now, but close() does not write them
    with pytest.raises(StoreError, match=r"3 unacknowledged row\(s\) still held \(seq 5..7\).*never acknowledged.*call flush\(\)"):
        s.close()
    with SessionStore(tmp_path / "log.db") as again:  # only acknowledged rows were journaled
        assert [r.seq for r in again.rows(sid)] == [0, 1, 2, 3, 4]


# --- L5 ---------------------------------------------------------------------------------

WRITER = """
import os, sys
from palpate.runs.store import MeasurementRow, SessionStore
path, sid, n, value = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
s = SessionStore(path)
if sid not in [i.id for i in s.sessions()]:
    s.create_session("raster", {}, session_id=sid)
s.acquire(sid)
s.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
start = s.info(sid).n_measurements
for i in range(start, start + n):
    s.append(sid, MeasurementRow(i, float(i), 0.1, 0.2, -0.1, 1e-3 * i, 2e-3, 3e-3, value, None, 1e-4, 1e-3 * i, 2e-3, 1, 1, -1, True))
    print("ack", i, flush=True)
if sys.argv[5] == "kill":
    os.kill(os.getpid(), 9)
s.close()
"""


def _writer(path: Path, sid: str, n: int, *, value: float = 1.0, kill: bool = True) -> list[int]:
    """Run a writer process: ``n`` acknowledged rows, then SIGKILL (its commits stay in
    the -wal, not checkpointed) or a clean close. Returns the acknowledged seqs."""
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    p = subprocess.run(
        [sys.executable, "-c", WRITER, str(path), sid, str(n), str(value), "kill" if kill else "close"],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert p.returncode == (-9 if kill else 0), p.stderr
    return [int(x.split()[1]) for x in p.stdout.splitlines() if x.startswith("ack ")]


def _snapshot(d: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(d.iterdir()) if f.is_file() and not f.name.endswith("-shm")}


def test_no_false_alarm_after_a_crash_or_a_clean_close(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    assert len(_writer(db, "s1", 120)) == 120  # killed: the commits are in the -wal
    assert Path(str(db) + "-wal").stat().st_size > 0
    with SessionStore(db) as s:
        assert s.info("s1").n_measurements == 120 and s.problems == []
    assert not Path(str(db) + "-wal").exists()  # a clean close checkpoints and removes it
    assert len(_writer(db, "s1", 30, kill=False)) == 30
    with SessionStore(db) as s:
        assert s.info("s1").n_measurements == 150


def test_a_deleted_wal_is_detected_with_the_number_of_samples_it_held(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    _writer(db, "s1", 50, kill=False)  # 50 rows checkpointed into the main file
    acked = _writer(db, "s1", 200)  # 200 more, acknowledged, only in the -wal
    assert len(acked) == 200
    Path(str(db) + "-wal").unlink()
    Path(str(db) + "-shm").unlink()
    before = _snapshot(tmp_path)
    for opener in (lambda: SessionStore(db), lambda: SessionStore.open_readonly(db)):
        with pytest.raises(StoreError, match="lost its write-ahead log: 200 acknowledged samples missing") as ei:
            opener()
        assert "session s1: 250 acknowledged, 50 in the log" in str(ei.value)
        assert _snapshot(tmp_path) == before, "a refused log must not be modified (no new -wal either)"
    # Salvage: read-only, with what is left, and says what is missing.
    with SessionStore.open_readonly(db, salvage=True) as ro:
        assert ro.info("s1").n_measurements == 50
        assert ro.problems and "200 acknowledged samples missing" in ro.problems[0]


def test_a_log_copied_without_its_wal_and_journal_refuses_to_open(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    _writer(db, "s1", 80)
    copy = tmp_path / "copy" / "log.db"
    copy.parent.mkdir()
    shutil.copy(db, copy)  # only the .db file: no -wal, no -acks
    with pytest.raises(StoreError, match="lost its write-ahead log: .*was not closed cleanly.*acknowledged samples may be missing"):
        SessionStore(copy)
    # A log closed cleanly can be copied alone.
    with SessionStore(db):
        pass
    shutil.copy(db, copy)
    with SessionStore(copy) as s:
        assert s.info("s1").n_measurements == 80


def test_a_wal_swapped_for_another_logs_is_detected(tmp_path: Path) -> None:
    # Another log entirely (its own id, its own session).
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    _writer(a, "sa", 150)
    _writer(b, "sb", 300)
    shutil.copy(Path(str(b) + "-wal"), Path(str(a) + "-wal"))
    Path(str(a) + "-shm").unlink()
    before = _snapshot(tmp_path)
    # SQLite ignores b's frames here: a looks like a valid log with 0 rows in session sa.
    with pytest.raises(StoreError, match=r"missing acknowledged samples \(150 missing\).*sa: 150 acknowledged, 0 in the log"):
        SessionStore(a)
    assert _snapshot(tmp_path) == before, "the refused log and its -wal must be left as they were"
    with SessionStore.open_readonly(a, salvage=True) as ro:
        assert ro.info("sa").n_measurements == 0 and "150 missing" in ro.problems[0]


def test_a_wal_swapped_for_a_clones_is_detected_even_when_sqlite_applies_it(tmp_path: Path) -> None:
    # A copy of the same log (same id, same session), written on elsewhere: SQLite replays
    # its WAL onto the original without complaint, giving the clone's rows.
    a = tmp_path / "a.db"
    _writer(a, "s1", 10, kill=False)
    clone_dir = tmp_path / "clone"
    clone_dir.mkdir()
    c = clone_dir / "a.db"
    shutil.copy(a, c)
    shutil.copy(Path(str(a) + "-acks"), Path(str(c) + "-acks"))
    _writer(a, "s1", 100, value=1.0)
    _writer(c, "s1", 100, value=2.0)  # as many rows, other values
    shutil.copy(Path(str(c) + "-wal"), Path(str(a) + "-wal"))
    Path(str(a) + "-shm").unlink()
    before = _snapshot(tmp_path)
    with pytest.raises(StoreError, match="row seq 109 is not the one acknowledged"):
        SessionStore(a)
    assert _snapshot(tmp_path) == before
    with SessionStore.open_readonly(a, salvage=True) as ro:  # what SQLite shows: the clone's rows
        assert ro.info("s1").n_measurements == 110 and ro.rows("s1")[-1].value == 2.0


def test_accept_missing_opens_records_it_and_starts_the_journal_over(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    _writer(db, "s1", 40)
    Path(str(db) + "-wal").unlink()
    with SessionStore(db, accept_missing=True) as s:
        assert s.problems and "acknowledged samples" in s.problems[0]
        ev = [e for e in s.events("s1") if e[1] == "acks_missing"]
        assert len(ev) == 1 and "missing" in ev[0][2]
        s.acquire("s1")
        s.append("s1", row(s.info("s1").n_measurements))
        s.release("s1")
    assert list(tmp_path.glob("log.db-acks.rejected-*"))
    with SessionStore(db) as s:  # consistent again
        assert s.problems == []


def test_a_run_stopped_by_a_full_disk_resumes_in_process_to_the_uninterrupted_result(tmp_path: Path) -> None:
    """L3 through the runner: the disk fills mid-run (a genuine SQLITE_FULL), the robot
    stops (hold only: a store fault), the failed sample stays in the buffer; room is made,
    ``execute`` is called again on the same store (the resume), flushes it first, re-homes
    and re-registers, and ends exactly where an uninterrupted run ends."""
    from dataclasses import replace

    from palpate.runs.runner import execute, physical_protocol, start_run

    spec = physical_protocol(width=0.02, height=0.02, nx=30, ny=30, tissue={"kind": "sigmoid", "shape": "disk", "area": 0.5e-4, "noise": 0.02})
    spec = replace(spec, protocol="raster", row_spacing=4e-3)

    def values(store: SessionStore, sid: str) -> list[tuple]:  # type: ignore[type-arg]
        return [r.as_tuple()[2:] for r in store.rows(sid)]  # not seq, t (t restarts with the re-homing)

    with SessionStore(tmp_path / "ref.db") as ref:
        rid = start_run(ref, spec)
        execute(ref, rid)
        want = values(ref, rid)
    store = SessionStore(tmp_path / "full.db")
    sid = start_run(store, spec)
    pages = store.db.execute("PRAGMA page_count").fetchone()[0]
    store.db.execute(f"PRAGMA max_page_count = {pages + 3}")  # the disk fills a few dozen samples in
    acked: list[int] = []
    with pytest.raises(StoreError, match="full"):
        execute(store, sid, on_commit=acked.append)
    assert 0 < len(acked) < len(want)
    assert [r.seq for r in store.rows(sid)] == acked
    assert store.buffer.pending == 1  # the sample whose commit failed: held, not acknowledged
    store.db.execute(f"PRAGMA max_page_count = {pages + 100_000}")  # room made
    execute(store, sid, on_commit=acked.append)
    assert acked == list(range(len(want)))  # the held sample acknowledged once flushed, then the rest
    assert values(store, sid) == want and store.info(sid).status == "complete"
    ts = [r.t for r in store.rows(sid)]  # the resumed robot's clock restarts; the stored time goes on
    assert all(b >= a for a, b in zip(ts, ts[1:], strict=False)), "t went backwards at the resume"
    assert store.buffer.flushed == 1 and store.buffer.refused == 0
    # The small status and event rows still fitted (free space on existing pages): the log
    # says how the robot stopped (a store fault: hold only) and why.
    ev = store.events(sid)
    assert ("safe_stop", "store: hold") in [(k, m[:11]) for _, k, m in ev] and "retract none" in next(m for _, k, m in ev if k == "safe_stop")
    assert any(k == "interrupted" and m.startswith("store: could not commit") for _, k, m in ev)
    store.close()


def test_the_journal_is_compacted_and_a_torn_line_is_ignored(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from palpate.runs import store as store_module

    monkeypatch.setattr(store_module._AckJournal, "COMPACT_BYTES", 4096)
    db = tmp_path / "log.db"
    with SessionStore(db) as s:
        sid = s.create_session("raster", {})
        with s.lock(sid):
            for i in range(300):
                s.append(sid, row(i))
        big = s.acks_path.stat().st_size
    small = Path(str(db) + "-acks").stat().st_size
    assert big > 4096 > small  # 300 lines -> the header and one line
    # A crash mid-write leaves a torn last line: ignored, the line before it counts.
    with open(str(db) + "-acks", "ab") as f:
        f.write(b'\n{"s":"' + sid.encode() + b'","n":9999,"q":9999,"d":"00')
    with SessionStore(db) as s:
        assert s.problems == [] and s.info(sid).n_measurements == 300
        with s.lock(sid):
            s.append(sid, row(300))  # the next line starts on its own line
    with SessionStore(db) as s:
        assert s.info(sid).n_measurements == 301
    assert not Path(str(db) + "-wal").exists()  # closed cleanly: checkpointed, no -wal, no alarm


def test_a_journal_that_belongs_to_another_log_or_to_a_deleted_one_is_refused(tmp_path: Path) -> None:
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    _writer(a, "s1", 10, kill=False)
    _writer(b, "s2", 10, kill=False)
    shutil.copy(Path(str(b) + "-acks"), Path(str(a) + "-acks"))
    with pytest.raises(StoreError, match="journal .* belongs to another log"):
        SessionStore(a)
    b.unlink()  # the log is deleted, its journal stays: a new log there must not start silently
    with pytest.raises(StoreError, match="no session log .* but its acknowledgement journal"):
        SessionStore(b)
    assert not b.exists()
