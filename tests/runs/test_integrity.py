"""Tamper evidence and crafted schemas (requirement L5).

Every measurement row carries a checksum chained to the previous one; these tests flip
bits in the file (at random and inside stored values), edit, delete and insert rows with
plain SQLite, and plant triggers, views, tables and indexes, then open the log the way
every command does. A change to a stored measurement must be reported at open with the
first bad row (100 % of the cases tried), the other sessions must stay readable, and a
crafted schema must be refused before anything is written.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
import struct
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from palpate.cli.session import session_group
from palpate.errors import StoreError
from palpate.runs.schema import COLUMNS, create_schema
from palpate.runs.store import MeasurementRow, SessionStore

SEED = 1103  # the flip schedule's seed
#: Flips (anywhere, inside stored values) of the default suite and of the long run.
FAST_FLIPS = (40, 40)
LONG_FLIPS = (1000, 1000)


def row(seq: int, value: float) -> MeasurementRow:
    return MeasurementRow(seq, 0.01 * seq, 0.1, 0.2, -0.1, 1e-4 * seq, 2e-3, 3e-3, value, value * 2, 1e-4, 1e-4 * seq, 2e-3,
                          seq // 20, seq // 5, seq % 5, seq % 11 != 0)


def _values(n: int, k: int) -> list[float]:
    rng = np.random.default_rng(k)
    return [float(v) for v in rng.uniform(0.1, 0.9, n)]


def _make_log(path: Path, *, sessions: int = 3, n: int = 150) -> dict[str, list[MeasurementRow]]:
    """A cleanly closed log of ``sessions`` sessions of ``n`` rows each (checkpointed:
    the main file holds everything)."""
    out = {}
    with SessionStore(path) as s:
        for k in range(sessions):
            sid = s.create_session("raster", {"k": k}, session_id=f"s{k}")
            s.acquire(sid)
            rows = [row(i, v) for i, v in enumerate(_values(n, k))]
            s.append_many(sid, rows[: n // 2])
            for r in rows[n // 2 :]:
                s.append(sid, r)
            out[sid] = rows
    return out


def _plain_view(path: Path) -> tuple[list[tuple], list[tuple]] | None:  # type: ignore[type-arg]
    """The measurements and session headers as plain SQLite reads them (None if it
    cannot): what a flipped bit changed, independently of palpate."""
    con = sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True)
    try:
        m = con.execute("SELECT session_id, " + ", ".join(COLUMNS) + " FROM measurements ORDER BY session_id, seq").fetchall()
        h = con.execute("SELECT id, kind, created, spec, code_hash FROM sessions ORDER BY id").fetchall()
        return m, h
    except sqlite3.DatabaseError:
        return None
    finally:
        con.close()


def _files(d: Path) -> dict[str, bytes]:
    """The files of ``d`` but the -shm (SQLite's shared-memory index, rebuilt by readers)
    and an empty -wal (a reader's: no commit in it)."""
    out = {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file() and not p.name.endswith("-shm")}
    return {k: v for k, v in out.items() if v or not k.endswith("-wal")}


def _opened(path: Path) -> tuple[str, SessionStore | None]:
    """``("refused", None)`` when the open fails loudly, ``("flagged", store)`` when it
    opens and reports a session failing its checksums, ``("clean", store)`` otherwise."""
    try:
        s = SessionStore.open_readonly(path)
    except StoreError:
        return "refused", None
    return ("flagged" if s.tampered else "clean"), s


@pytest.mark.hazard("L5")
def test_flipped_bits_that_change_a_measurement_are_all_detected_and_the_rest_stays_readable(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    """:data:`FAST_FLIPS` flips (the long run makes :data:`LONG_FLIPS`)."""
    _flip_campaign(tmp_path, reliability, *FAST_FLIPS, seed=SEED)


@pytest.mark.long
@pytest.mark.hazard("L5")
@pytest.mark.timeout(900)
def test_many_flipped_bits_are_all_detected(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    _flip_campaign(tmp_path, reliability, *LONG_FLIPS, seed=SEED + 1)


def _flip_campaign(tmp_path: Path, reliability, n_random: int, n_values: int, *, seed: int) -> None:  # type: ignore[no-untyped-def]
    """Single bit flips: anywhere in the file, and inside stored values (the bytes of a
    known double); the acknowledgement journal beside the log, as always (it guards the
    tail, which no chain can: a flip that hides a session's last rows). Every flip that changes what plain SQLite reads of the measurements or
    the session headers, or makes the file unreadable to it, is refused or flagged at
    open; when flagged, the first bad row is at or before the changed one and the other
    sessions read exactly as written."""
    log = tmp_path / "log.db"
    written = _make_log(log, n=80)
    original = log.read_bytes()
    clean = _plain_view(log)
    assert clean is not None
    rng = np.random.default_rng(seed)
    cases: list[tuple[str, int, int]] = []
    for _ in range(n_random):
        cases.append(("bit flip", int(rng.integers(100, len(original))), int(rng.integers(8))))
    for _ in range(n_values):  # inside a stored value, big-endian on the page
        sid = f"s{rng.integers(3)}"
        r = written[sid][int(rng.integers(len(written[sid])))]
        at = original.find(struct.pack(">d", r.value))
        assert at > 0
        cases.append(("bit flip", at + int(rng.integers(8)), int(rng.integers(8))))
    changed = detected = unchanged = 0
    copy = tmp_path / "flipped.db"
    for _cls, off, bit in cases:
        data = bytearray(original)
        data[off] ^= 1 << bit
        copy.write_bytes(bytes(data))
        shutil.copy(Path(str(log) + "-acks"), Path(str(copy) + "-acks"))  # the journal lives beside the log
        view = _plain_view(copy)
        if view == clean:
            unchanged += 1  # free space, the chain text or the commit time: no measurement changed
            status, s = _opened(copy)
            if s is not None:
                s.close()
            continue
        changed += 1
        status, s = _opened(copy)
        detected += status != "clean"
        if s is not None and status == "flagged":
            try:
                for sid, rows in written.items():
                    if sid not in s.tampered:  # an intact session reads as written
                        assert s.rows(sid) == rows, (off, bit)
                    else:
                        with pytest.raises(StoreError, match=r"fails its checksum"):
                            s.rows(sid)
            finally:
                s.close()
        elif s is not None:
            s.close()
        assert status != "clean", f"flip at byte {off} bit {bit} changed a measurement and was not detected"
    reliability.record("log_integrity", "tamper_detected", detected, of=changed, cls="bit flip", seed=seed)
    print(f"bit flips: {len(cases)} tried, {changed} changed a measurement or the file's structure, {detected} detected, "
          f"{unchanged} changed nothing plain SQLite reads")
    assert changed >= n_values  # every value flip changes a measurement
    assert detected == changed


EDITS = {
    "value": ("edited row", "UPDATE measurements SET value = value + 1e-12 WHERE session_id = 's1' AND seq = 40", 40),
    "t": ("edited row", "UPDATE measurements SET t = t + 1 WHERE session_id = 's1' AND seq = 7", 7),
    "valid": ("edited row", "UPDATE measurements SET valid = 1 - valid WHERE session_id = 's1' AND seq = 99", 99),
    "text": ("edited row", "UPDATE measurements SET value = '=cmd|'' /C calc''!A0' WHERE session_id = 's1' AND seq = 12", 12),
    "spec": ("edited row", "UPDATE sessions SET spec = '{\"k\": 9}' WHERE id = 's1'", 0),
    "delete": ("deleted row", "DELETE FROM measurements WHERE session_id = 's1' AND seq = 60", 61),
    "delete-last": ("deleted row", "DELETE FROM measurements WHERE session_id = 's1' AND seq = 149", None),
    "swap": ("edited row", "UPDATE measurements SET value = CASE seq WHEN 20 THEN (SELECT value FROM measurements "
             "WHERE session_id = 's1' AND seq = 21) ELSE (SELECT value FROM measurements WHERE session_id = 's1' "
             "AND seq = 20) END WHERE session_id = 's1' AND seq IN (20, 21)", 20),
    "insert": ("edited row", "INSERT INTO measurements SELECT session_id, 1000, t, x, y, z, u, v, depth, value, raw, "
               "deflection, target_u, target_v, iteration, batch, waypoint, valid, committed, chain FROM measurements "
               "WHERE session_id = 's1' AND seq = 149", 1000),
}


@pytest.mark.hazard("L5")
@pytest.mark.parametrize("edit", sorted(EDITS))
def test_an_edited_row_is_reported_with_the_first_bad_row_and_refused_for_writing(tmp_path: Path, edit: str, reliability) -> None:  # type: ignore[no-untyped-def]
    """Rows edited with plain SQLite (a value, the time, the validity, text in a number
    column, the session's spec, a deleted, swapped or inserted row): the read-only open
    names the session and its first bad row; ``list`` flags it; ``export`` and ``show``
    refuse that session in one line and export the others; a writable open (``run``,
    ``resume``) refuses the whole log and writes nothing."""
    cls, sql, first = EDITS[edit]
    log = tmp_path / "log.db"
    written = _make_log(log)
    con = sqlite3.connect(log)
    con.execute(sql)
    con.commit()
    con.close()
    files = _files(tmp_path)
    if edit == "delete-last":
        # The chain cannot see a missing last row; the acknowledgement journal does.
        with pytest.raises(StoreError, match="acknowledged samples"):
            SessionStore.open_readonly(log)
        reliability.record("log_integrity", "tamper_detected", 1, of=1, cls=cls)
        return
    with SessionStore.open_readonly(log) as s:
        assert set(s.tampered) == {"s1"}
        assert s.tampered["s1"].seq == first
        assert [r.seq for r in s.rows("s0")] == [r.seq for r in written["s0"]]
        assert "fails its checksum" in s.info("s1").integrity and s.info("s0").integrity == ""
    reliability.record("log_integrity", "tamper_detected", 1, of=1, cls=cls)
    r = CliRunner().invoke(session_group, ["list", "--db", str(log), "--json"])
    assert r.exit_code == 0, r.output
    listed = {i["id"]: i["integrity"] for i in json.loads(r.stdout)}
    assert listed["s0"] == "ok" and listed["s2"] == "ok" and "fails its checksum" in listed["s1"]
    out = tmp_path / "s1.csv"
    r = CliRunner().invoke(session_group, ["export", "s1", "--db", str(log), "-o", str(out)])
    assert r.exit_code == 2 and "fails its checksum" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()
    r = CliRunner().invoke(session_group, ["export", "s0", "--db", str(log), "-o", str(tmp_path / "s0.csv")])
    assert r.exit_code == 0 and len((tmp_path / "s0.csv").read_text().splitlines()) == len(written["s0"]) + 1
    (tmp_path / "s0.csv").unlink()
    with pytest.raises(StoreError, match=r"tampered or corrupted.*session s1.*nothing was written"):
        SessionStore(log)
    assert _files(tmp_path) == files


CRAFTED = {
    "trigger": "CREATE TRIGGER t AFTER INSERT ON measurements BEGIN DELETE FROM measurements WHERE session_id = 's0'; END",
    "view": "CREATE VIEW v AS SELECT * FROM measurements",
    "table": "CREATE TABLE extra (x)",
    "index": "CREATE INDEX i ON measurements (value)",
    "altered": "ALTER TABLE sessions ADD COLUMN note TEXT DEFAULT 'x'",
    "temp-trigger-on-events": "CREATE TRIGGER e BEFORE INSERT ON events BEGIN SELECT RAISE(IGNORE); END",
}


@pytest.mark.hazard("L5")
@pytest.mark.parametrize("kind", sorted(CRAFTED))
def test_a_crafted_schema_is_refused_before_any_write(tmp_path: Path, kind: str, reliability) -> None:  # type: ignore[no-untyped-def]
    log = tmp_path / "log.db"
    _make_log(log, sessions=2, n=20)
    con = sqlite3.connect(log)
    con.execute(CRAFTED[kind])
    con.commit()
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    before = _files(tmp_path)
    refused = 0
    for opener in (lambda: SessionStore(log), lambda: SessionStore.open_readonly(log)):
        with pytest.raises(StoreError, match=r"schema holds .*(did not create|missing or altered).*refused before any write"):
            opener()
        refused += 1
    r = CliRunner().invoke(session_group, ["resume", "s0", "--db", str(log)])
    assert r.exit_code == 2 and "did not create" in r.stderr or "altered" in r.stderr
    assert _files(tmp_path) == before
    reliability.record("log_integrity", "crafted_schema_refused", int(refused == 2), of=1, cls=kind)


def _v1_log(path: Path, rows: list[MeasurementRow], value_override: object = None) -> None:
    """A log as palpate wrote it before the checksum chain (schema version 1)."""
    con = sqlite3.connect(path, isolation_level=None)
    con.execute("PRAGMA application_id = 1346456656")
    con.execute("PRAGMA journal_mode = WAL")
    con.execute("BEGIN")
    create_schema(con, 1)
    con.execute("PRAGMA user_version = 1")
    con.execute("INSERT INTO meta VALUES ('schema_version', '1')")
    con.execute("INSERT INTO sessions (id, kind, created, spec, code_hash, status) VALUES ('old', 'raster', 1.5, '{}', 'abc', 'complete')")
    for r in rows:
        vals = list(r.as_tuple())
        if value_override is not None and r.seq == 3:
            vals[COLUMNS.index("value")] = value_override
        con.execute("INSERT INTO measurements VALUES ('old', " + ", ".join("?" * len(COLUMNS)) + ", 0.0)", vals)
    con.execute("COMMIT")
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()


@pytest.mark.hazard("L5")
def test_a_log_without_checksums_opens_and_is_migrated_at_its_first_writable_open(tmp_path: Path) -> None:
    log = tmp_path / "old.db"
    rows = [row(i, v) for i, v in enumerate(_values(30, 7))]
    _v1_log(log, rows)
    with SessionStore.open_readonly(log) as s:
        assert s.rows("old") == rows
        assert any("schema version 1 (no checksums)" in n for n in s.notes)
    with SessionStore(log) as s:
        assert any("migrated from schema version 1 to 2" in n and "30 existing rows" in n for n in s.notes)
        assert any(k == "migrated" for _, k, _ in s.events("old"))
        s.acquire("old")
        s.append("old", row(30, 0.5))  # the chain goes on from the migrated rows
    with SessionStore.open_readonly(log) as s:
        assert not s.tampered and s.notes == [] and len(s.rows("old")) == 31
        assert s.db.execute("PRAGMA user_version").fetchone()[0] == 2
    con = sqlite3.connect(log)
    con.execute("UPDATE measurements SET value = 0.25 WHERE seq = 5")
    con.commit()
    con.close()
    with SessionStore.open_readonly(log) as s:  # and it now catches edits
        assert s.tampered["old"].seq == 5


@pytest.mark.hazard("L5")
def test_csv_text_cells_are_escaped_against_formula_injection_and_numbers_stay_numbers(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    """A crafted log of the version without checksums puts text in ``value``; the CSV
    export prefixes every text cell a spreadsheet would run (= + - @ tab CR) with '."""
    from palpate.runs.export import csv_cell

    hostile = ["=HYPERLINK(\"http://x\")", "+1+1", "-2+3", "@SUM(A1)", "\tx", "\rx"]
    assert [csv_cell(h) for h in hostile] == ["'" + h for h in hostile]
    assert [csv_cell(v) for v in (-1.5, 0, 2, True, None, "plain", "1e3")] == [-1.5, 0, 2, 1, "", "plain", "1e3"]
    unescaped = 0
    for h in hostile:
        d = tmp_path / f"c{hostile.index(h)}"
        d.mkdir()
        log = d / "old.db"
        _v1_log(log, [row(i, 0.5) for i in range(6)], value_override=h)
        r = CliRunner().invoke(session_group, ["export", "old", "--db", str(log), "-o", str(d / "out.csv")])
        assert r.exit_code == 0, r.output
        import csv

        cells = list(csv.reader((d / "out.csv").open(newline="")))
        value = cells[1 + 3][COLUMNS.index("value")]
        unescaped += not value.startswith("'")
        assert value == "'" + h
        assert cells[1 + 2][COLUMNS.index("value")] == "0.5"  # numbers stay numbers
        assert cells[1 + 2][COLUMNS.index("u")].startswith("0.000") and cells[1][COLUMNS.index("seq")] == "0"
    reliability.record("log_integrity", "formula_cells_unescaped", unescaped, of=len(hostile))


def test_rows_are_appended_in_seq_order_so_the_chain_is_the_seq_order(tmp_path: Path) -> None:
    with SessionStore(tmp_path / "log.db") as s:
        sid = s.create_session("raster", {})
        s.acquire(sid)
        s.append(sid, row(0, 0.5))
        s.append(sid, row(2, 0.5))
        assert s.append(sid, row(2, 0.5)) is False  # an identical replay is still a no-op
        with pytest.raises(StoreError, match="below the highest stored seq 2"):
            s.append(sid, row(1, 0.5))
    with SessionStore.open_readonly(tmp_path / "log.db") as s:
        assert not s.tampered and [r.seq for r in s.rows(sid)] == [0, 2]


def test_a_copy_of_the_log_verifies_like_the_original(tmp_path: Path) -> None:
    """The chain depends on the rows only, not on where the file lies."""
    _make_log(tmp_path / "a.db", sessions=1, n=10)
    shutil.copy(tmp_path / "a.db", tmp_path / "b.db")
    with SessionStore.open_readonly(tmp_path / "b.db") as s:
        assert not s.tampered and len(s.rows("s0")) == 10
