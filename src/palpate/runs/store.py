"""The session store: one SQLite file (WAL) holding sessions and every measurement.

A measurement is durable once :meth:`SessionStore.append` returns: each one is
committed (WAL, ``synchronous=NORMAL`` by default, ``FULL`` on request) before the
caller may use it, and appending is idempotent on ``(session, seq)``, so a resumed run
that replays samples never duplicates them. A session is written by one process at a
time: :meth:`SessionStore.lock` refuses a second writer with "session locked by pid N"
(a lock left by a killed process is taken over once that process is gone). A connection
is never used across ``fork()``.

**The log cannot be written (requirement L3).** When a commit fails (disk full, I/O
error, a read-only file: ``sqlite3.OperationalError``), ``append`` raises
:class:`~palpate.errors.StoreError` (nothing is acknowledged: the robot must stop) and
keeps the rows in a bounded in-memory buffer (``max_pending`` rows, default
:data:`MAX_PENDING`); later rows of that session are held behind them, in order, and not
written until an explicit :meth:`SessionStore.flush` succeeds (at a resume, or when the
operator has made room). Past the bound, rows are refused with an error, never dropped;
:attr:`SessionStore.buffer` reports the counts, and :meth:`SessionStore.close` raises,
naming the rows still held (it does not write them).

**Files that are not what they claim (L5).** Files that are not palpate session logs,
are corrupt, or have a newer schema fail loudly (:class:`~palpate.errors.StoreError`,
"session log corrupt or unsupported") and are never modified;
:meth:`SessionStore.open_readonly` opens a log read-only for export or salvage. A log's
``-wal`` file holds every commit since the last checkpoint, so a log whose ``-wal`` was
deleted, or replaced by another database's, opens in SQLite as a shorter valid session.
Two records catch that: an acknowledgement journal beside the log (``<log>-acks``, one
line per commit: each session's acknowledged count, highest seq and a digest of that
row; fsynced when ``synchronous="FULL"``), compared with the log at every open ("session
log lost its write-ahead log: N acknowledged samples missing"), and a mark in the main
file (checkpointed) that the log is open for writing, so a log copied without its
``-wal`` and journal still refuses to open when it was not closed cleanly.

**What is safe to open, opens; what was changed, says so (L5).** Every open-time check
reads the log as SQLite does (main file plus ``-wal``), so a log stopped by a full disk
opens again once there is room. A log on read-only storage opens read-only, with a note
in :attr:`~SessionStore.notes`. Every measurement row carries a checksum chained to the
previous one (:mod:`palpate.runs.schema`); a session whose chain breaks is in
:attr:`~SessionStore.tampered` with its first bad row, its :meth:`~SessionStore.rows` are
refused (unless ``salvage``), the other sessions read as usual, and a writable open
refuses the log. A schema with objects palpate did not create is refused before any
write; a log of schema version 1 gets its chain at its first writable open. A ``running``
session whose writer is gone reads ``interrupted`` (:mod:`palpate.runs.locking`). The
guarantees are stated in docs/session-log.md.
"""


from __future__ import annotations

import contextlib
import json
import math
import os
import sqlite3
import time
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from palpate.errors import ConfigError, StoreError
from palpate.runs.export import export_csv, export_parquet
from palpate.runs.integrity import ChainBreak, OpenChecks, corrupt
from palpate.runs.journal import MAX_PENDING, AckJournal, BufferStatus
from palpate.runs.locking import SessionLocks
from palpate.runs.outputs import check_session_id, log_files
from palpate.runs.schema import (
    APPLICATION_ID,
    COLUMNS,
    SCHEMA_VERSION,
    MeasurementRow,
    SessionInfo,
    canonical_values,
    chain_link,
    chain_seed,
    code_hash,
    create_schema,
    migrate,
    row_digest,
)

__all__ = [
    "SessionStore",
    "SessionInfo",
    "MeasurementRow",
    "BufferStatus",
    "MAX_PENDING",
    "SCHEMA_VERSION",
    "APPLICATION_ID",
    "code_hash",
    "COLUMNS",
]

_AckJournal = AckJournal


class _WriteFailed(StoreError):
    """A write the log could not take (``sqlite3.OperationalError``: disk full, I/O
    error, read-only); ``__cause__`` is the SQLite error."""



class SessionStore(OpenChecks, SessionLocks):
    """A palpate session log at ``path`` (created if missing and ``create``).

    ``synchronous``: ``"NORMAL"`` (default; with WAL a killed process keeps every
    committed row intact) or ``"FULL"`` (also durable across power loss; the
    acknowledgement journal is then fsynced after every commit too). ``max_pending``:
    the bound of the buffer of rows a failed commit leaves unacknowledged (L3).
    ``accept_missing``: open a writable log although acknowledged samples are missing
    from it (L5), recording that as an ``acks_missing`` event of each affected session
    (of every session when the count is unknown), setting the old journal aside
    (``-acks.rejected-<time>``) and starting a new one from what the log holds; without
    it such a log refuses to open. ``salvage`` (read-only only): the same, read-only,
    with :attr:`problems` saying what is missing.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        create: bool = True,
        readonly: bool = False,
        synchronous: str = "NORMAL",
        busy_timeout: float = 10.0,
        max_pending: int = MAX_PENDING,
        accept_missing: bool = False,
        salvage: bool = False,
    ) -> None:
        if synchronous not in ("NORMAL", "FULL"):
            raise ConfigError(f"synchronous must be 'NORMAL' or 'FULL'; got {synchronous!r}")
        if not (isinstance(max_pending, int) and not isinstance(max_pending, bool) and max_pending >= 0):
            raise ConfigError(f"max_pending must be an integer >= 0 rows; got {max_pending!r}")
        if salvage and not readonly:
            raise ConfigError("salvage opens a log read-only: use SessionStore.open_readonly(path, salvage=True)")
        self.path = Path(path)
        self.readonly = readonly
        self.acks_path = Path(str(self.path) + "-acks")
        #: What the open found wrong and let pass (``salvage`` or ``accept_missing``).
        self.problems: list[str] = []
        #: What the open did or found that a user should hear (read-only storage, a
        #: migration, a log without checksums), one line each; sessions that fail their
        #: checksums are in :attr:`tampered`.
        self.notes: list[str] = []
        #: Sessions whose checksum chain breaks, with the first bad row (:class:`ChainBreak`).
        self.tampered: dict[str, ChainBreak] = {}
        self.salvage = salvage
        self._version = SCHEMA_VERSION
        self._tips: dict[str, tuple[int, str]] = {}
        self._pid = os.getpid()
        self._locks: set[str] = set()
        self._pending: dict[str, list[MeasurementRow]] = {}
        self._max_pending = int(max_pending)
        self._held = self._flushed = self._refused = self._failures = 0
        self._last_error = ""
        self._acked: dict[str, tuple[int, int, str]] = {}
        self._affected: set[str] = set()
        self._journal: _AckJournal | None = None
        exists = self.path.exists()
        if not exists and (readonly or not create):
            raise StoreError(f"no session log at {str(self.path)!r}")
        journal = _AckJournal.read(self.acks_path)
        wal_present = Path(str(self.path) + "-wal").exists()
        log_id = self._check_files(exists, journal, wal_present, accept=accept_missing or salvage)
        ro_storage = exists and self._on_readonly_storage(readonly=readonly)
        if exists:
            check = self._check_existing(log_id, journal, wal_present, ro_storage, accept=accept_missing or salvage, busy_timeout=busy_timeout)
            if readonly:
                self._db = check
                return
            check.close()
        self._db = self._connect(readonly=False, busy_timeout=busy_timeout)
        try:
            if not exists:
                self._create()
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise StoreError(f"could not put {str(self.path)!r} in WAL mode (got {mode!r})")
            self._db.execute(f"PRAGMA synchronous={synchronous}")
            self._open_for_writing(log_id, journal, fsync=synchronous == "FULL")
        except sqlite3.DatabaseError as exc:
            self._db.close()
            raise corrupt(self.path, str(exc)) from exc
        except StoreError:
            self._db.close()
            if self._journal is not None:
                self._journal.close()
            raise

    def files(self) -> list[Path]:
        """The log and its companion files (``-wal``, ``-shm``, ``-journal``, ``-acks``):
        never an output's target."""
        return log_files(self.path)

    @classmethod
    def open_readonly(cls, path: str | os.PathLike[str], *, salvage: bool = False) -> SessionStore:
        """Open an existing log read-only (export, a dashboard). A log that lost
        acknowledged samples (L5) refuses to open unless ``salvage``: then it opens with
        what it holds, and :attr:`problems` says what is missing."""
        return cls(path, readonly=True, salvage=salvage)

    def _open_for_writing(self, log_id: str | None, journal: tuple[str, dict[str, tuple[int, int, str]]] | None, *, fsync: bool) -> None:
        """Give the log an id, migrate an older schema, mark it open for writing in the
        main file (checkpointed), and open its journal (starting it over after
        ``accept_missing``)."""
        with self._tx() as db:
            if self._version < SCHEMA_VERSION:
                self._migrate(db)
            if log_id is None:
                log_id = uuid.uuid4().hex
                db.execute("INSERT OR REPLACE INTO meta VALUES ('log_id', ?)", (log_id,))
            db.execute("INSERT OR REPLACE INTO meta VALUES ('wal', 'open')")
            for msg in self.problems:
                for sid in sorted(self._affected) or [r[0] for r in db.execute("SELECT id FROM sessions")]:
                    db.execute("INSERT INTO events VALUES (?, ?, 'acks_missing', ?)", (sid, time.time(), msg))
        self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        if self.problems and self.acks_path.exists():
            self.acks_path.replace(Path(str(self.acks_path) + f".rejected-{int(time.time())}"))
        self._journal = _AckJournal(self.acks_path, fsync=fsync)
        self._journal.open(log_id)
        if self.problems:
            for sid in [r[0] for r in self._db.execute("SELECT DISTINCT session_id FROM measurements")]:
                self._ack_state(sid)
                n, q, d = self._acked[sid]
                self._journal.record(sid, n, q, d)


    def _create(self) -> None:
        self._db.execute(f"PRAGMA application_id={APPLICATION_ID}")
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("BEGIN IMMEDIATE")
        try:
            create_schema(self._db)
            self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            self._db.execute("INSERT OR REPLACE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            self._db.execute("INSERT OR REPLACE INTO meta VALUES ('created', ?)", (repr(time.time()),))
            self._db.execute("COMMIT")
        except BaseException:
            with contextlib.suppress(sqlite3.Error):
                self._db.execute("ROLLBACK")
            raise
        self._version = SCHEMA_VERSION

    def _migrate(self, db: sqlite3.Connection) -> None:
        """Bring an older log to :data:`SCHEMA_VERSION` (in the caller's transaction,
        :func:`palpate.runs.schema.migrate`), recorded as a ``migrated`` event of every
        session and in :attr:`notes`."""
        old = self._version
        counts = migrate(db, old)
        for sid, n in counts:
            msg = f"schema {old} -> {SCHEMA_VERSION}: checksums computed for the {n} rows as they were"
            db.execute("INSERT INTO events VALUES (?, ?, 'migrated', ?)", (sid, time.time(), msg))
        self._version = SCHEMA_VERSION
        self.notes.append(
            f"session log {str(self.path)!r} migrated from schema version {old} to {SCHEMA_VERSION}: checksums computed "
            f"for its {sum(n for _, n in counts)} existing rows as they are (they could not be verified before)"
        )

    # --- plumbing ---------------------------------------------------------------------
    @property
    def db(self) -> sqlite3.Connection:
        if os.getpid() != self._pid:
            raise StoreError(
                f"this SessionStore was opened by pid {self._pid} and is used in pid {os.getpid()}: "
                "never carry a database connection across fork(); open a new store in the child"
            )
        return self._db

    @contextlib.contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """One write transaction; a write the log cannot take (disk full, I/O error,
        read-only: ``sqlite3.OperationalError``) raises :class:`_WriteFailed`."""
        db = self.db
        if self.readonly:
            raise StoreError(f"session log {str(self.path)!r} is open read-only")
        try:
            db.execute("BEGIN IMMEDIATE")
            try:
                yield db
            except BaseException:
                if db.in_transaction:  # SQLite may have rolled back already (SQLITE_FULL)
                    with contextlib.suppress(sqlite3.Error):
                        db.execute("ROLLBACK")
                raise
            db.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            if db.in_transaction:
                with contextlib.suppress(sqlite3.Error):
                    db.execute("ROLLBACK")
            raise _WriteFailed(f"could not write to {str(self.path)!r}: {exc}") from exc

    def close(self) -> None:
        """Release this process's locks, mark the log closed cleanly (checkpointed) and
        close it. Rows still held from a failed commit are not written here (only an
        explicit :meth:`flush` writes them): ``StoreError`` is raised after closing, saying
        which rows were never written nor acknowledged and are lost with this process."""
        if os.getpid() != self._pid:
            return
        lost = [(sid, r.seq) for sid, rows in self._pending.items() for r in rows]
        for sid in list(self._locks):
            with contextlib.suppress(Exception):
                self.release(sid)
        if not self.readonly:
            with contextlib.suppress(StoreError, sqlite3.Error):
                with self._tx() as db:
                    db.execute("INSERT OR REPLACE INTO meta VALUES ('wal', 'closed')")
                self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        if self._journal is not None:
            with contextlib.suppress(OSError):
                self._journal.compact()
            self._journal.close()
            self._journal = None
        self._db.close()
        if lost:
            seqs = sorted(q for _, q in lost)
            raise StoreError(
                f"closed {str(self.path)!r} with {len(lost)} unacknowledged row(s) still held (seq {seqs[0]}..{seqs[-1]}): "
                f"never written, never acknowledged, and lost with this process (last error: {self._last_error}); "
                "call flush() before close() to write them"
            )

    def __enter__(self) -> SessionStore:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
            return
        # An error is on its way out: it is the one to see (a log that could not take a
        # commit already said its rows are held, not acknowledged); closing says it again.
        with contextlib.suppress(StoreError):
            self.close()

    def integrity_check(self) -> str:
        """``PRAGMA integrity_check`` ('ok' when sound)."""
        rows = self.db.execute("PRAGMA integrity_check").fetchall()
        return "; ".join(str(r[0]) for r in rows)

    # --- sessions ---------------------------------------------------------------------
    def create_session(self, kind: str, spec: dict[str, Any], *, session_id: str | None = None) -> str:
        """Create a session of ``kind`` with its JSON ``spec``; returns its id."""
        sid = check_session_id(session_id) if session_id is not None else uuid.uuid4().hex[:12]
        text = json.dumps(spec, sort_keys=True, allow_nan=False)
        try:
            with self._tx() as db:
                db.execute(
                    "INSERT INTO sessions (id, kind, created, spec, code_hash, status) VALUES (?, ?, ?, ?, ?, 'created')",
                    (sid, kind, time.time(), text, code_hash()),
                )
                db.execute("INSERT INTO events VALUES (?, ?, 'created', ?)", (sid, time.time(), kind))
        except sqlite3.IntegrityError as exc:
            raise StoreError(f"session {sid!r} already exists") from exc
        return sid

    def sessions(self) -> list[SessionInfo]:
        """All sessions, oldest first."""
        rows = self.db.execute("SELECT id FROM sessions ORDER BY created, id").fetchall()
        return [self.info(r[0]) for r in rows]

    def info(self, session_id: str) -> SessionInfo:
        r = self.db.execute(
            "SELECT id, kind, created, spec, code_hash, status, reason, plane FROM sessions WHERE id = ?", (session_id,)
        ).fetchone()
        if r is None:
            known = [x[0] for x in self.db.execute("SELECT id FROM sessions ORDER BY created").fetchall()]
            raise StoreError(f"no session {session_id!r} in {str(self.path)!r}; known: {', '.join(known) or 'none'}")
        n = self.db.execute("SELECT COUNT(*) FROM measurements WHERE session_id = ?", (session_id,)).fetchone()[0]
        status, reason = str(r[5]), str(r[6])
        if status == "running":
            stale = self._stale_lock(session_id)
            if stale:
                status, reason = "interrupted", stale
        broken = self.tampered.get(session_id)
        return SessionInfo(
            r[0], r[1], r[2], json.loads(r[3]), r[4], status, reason, int(n), json.loads(r[7]) if r[7] else None,
            integrity="" if broken is None else broken.describe(),
        )

    def set_status(self, session_id: str, status: str, reason: str = "") -> None:
        if status not in ("created", "running", "interrupted", "complete"):
            raise ConfigError(f"unknown session status {status!r}")
        with self._tx() as db:
            db.execute("UPDATE sessions SET status = ?, reason = ? WHERE id = ?", (status, reason, session_id))
            db.execute("INSERT INTO events VALUES (?, ?, ?, ?)", (session_id, time.time(), status, reason))

    def set_plane(self, session_id: str, plane: dict[str, Any]) -> None:
        with self._tx() as db:
            db.execute("UPDATE sessions SET plane = ? WHERE id = ?", (json.dumps(plane), session_id))
            db.execute("INSERT INTO events VALUES (?, ?, 'registered', ?)", (session_id, time.time(), json.dumps(plane)))

    def event(self, session_id: str, kind: str, message: str = "") -> None:
        with self._tx() as db:
            db.execute("INSERT INTO events VALUES (?, ?, ?, ?)", (session_id, time.time(), kind, message))

    def events(self, session_id: str) -> list[tuple[float, str, str]]:
        rows = self.db.execute("SELECT t, kind, message FROM events WHERE session_id = ? ORDER BY rowid", (session_id,))
        return [(float(a), str(b), str(c)) for a, b, c in rows.fetchall()]

    # --- measurements ------------------------------------------------------------------
    def append(self, session_id: str, row: MeasurementRow) -> bool:
        """Commit one measurement; True if new, False if the identical row was there.

        Idempotent on ``(session, seq)``: an identical row is a no-op; a different row
        with the same seq raises ``StoreError`` (a replay that diverged).
        """
        return self.append_many(session_id, [row]) == 1

    def append_many(self, session_id: str, rows: Sequence[MeasurementRow]) -> int:
        """Commit ``rows`` in one transaction; returns how many were new.

        When the log cannot take the write (disk full, I/O error, read-only), or rows of
        this session are already held from an earlier failure, nothing is committed or
        acknowledged: the rows join the bounded buffer behind those held (see the module
        docstring) and ``StoreError`` is raised; past the bound they are refused, with
        ``StoreError`` too. :meth:`flush` writes what is held.
        """
        self._require_lock(session_id)
        rows = list(rows)
        if self._pending.get(session_id):
            self._hold(session_id, rows)
            raise StoreError(
                f"session {session_id}: {self.pending} unacknowledged row(s) are held in memory since a write to "
                f"{str(self.path)!r} failed ({self._last_error}); these {len(rows)} wait behind them, not acknowledged. "
                "Call flush() once the problem is cleared (the robot must stay stopped)"
            )
        try:
            with self._tx() as db:
                new, tip = self._insert_all(db, session_id, rows)
        except _WriteFailed as exc:
            self._failures += 1
            self._last_error = str(exc.__cause__)
            self._hold(session_id, rows)
            raise StoreError(
                f"could not commit to {str(self.path)!r}: {exc.__cause__} (the robot must stop); "
                f"{len(rows)} row(s) not acknowledged, held in memory ({self.pending} held, bound {self._max_pending}): "
                "nothing was dropped; call flush() when the problem is cleared"
            ) from exc
        self._tips[session_id] = tip
        self._acknowledge(session_id, rows, new)
        return new

    def _insert_all(self, db: sqlite3.Connection, session_id: str, rows: Sequence[MeasurementRow]) -> tuple[int, tuple[int, str]]:
        """Insert ``rows`` in the open transaction, each chained to the one before:
        (how many were new, the session's new chain tip). The tip is the caller's to keep
        once the transaction commits."""
        tip = self._tips[session_id]
        new = 0
        for row in rows:
            n, tip = self._insert(db, session_id, row, tip)
            new += n
        return new, tip

    def _insert(self, db: sqlite3.Connection, session_id: str, row: MeasurementRow, tip: tuple[int, str]) -> tuple[int, tuple[int, str]]:
        """Insert one row after the chain ``tip`` (highest seq, its digest): 1 and the new
        tip, or 0 and ``tip`` when the identical row is there already; a different row with
        the same seq, or a new row below the highest stored seq (the chain runs in seq
        order), raises ``StoreError``."""
        values = row.as_tuple()
        if row.seq > tip[0]:
            link = chain_link(tip[1], canonical_values(values))
            cur = db.execute(
                "INSERT OR IGNORE INTO measurements (session_id, " + ", ".join(COLUMNS) + ", committed, chain) "
                "VALUES (?, " + ", ".join("?" * len(COLUMNS)) + ", ?, ?)",
                (session_id, *values, time.time(), link),
            )
            if cur.rowcount == 1:
                return 1, (row.seq, link)
        old = db.execute(
            "SELECT " + ", ".join(COLUMNS) + " FROM measurements WHERE session_id = ? AND seq = ?",
            (session_id, row.seq),
        ).fetchone()
        if old is None:
            raise StoreError(
                f"session {session_id}: measurement seq {row.seq} is new but below the highest stored seq {tip[0]} "
                "(rows are appended in seq order); nothing was written"
            )
        if not _same(old, values, skip=(1,)):
            raise StoreError(
                f"session {session_id}: measurement seq {row.seq} is already stored with different values "
                "(a replay diverged from the log); nothing was written"
            )
        return 0, tip

    def _hold(self, session_id: str, rows: list[MeasurementRow]) -> None:
        """Put ``rows`` in the buffer, or refuse them all (``StoreError``) past its bound."""
        if self.pending + len(rows) > self._max_pending:
            self._refused += len(rows)
            seqs = [r.seq for r in rows]
            span = f"seq {min(seqs)}..{max(seqs)}" if seqs else "no rows"
            raise StoreError(
                f"session log {str(self.path)!r} cannot be written ({self._last_error}) and its buffer is full: "
                f"{self.pending} row(s) held (bound {self._max_pending}); these {len(rows)} ({span}) are REFUSED: "
                "not stored anywhere. Stop the acquisition, clear the problem and call flush()"
            )
        self._pending.setdefault(session_id, []).extend(rows)
        self._held += len(rows)

    @property
    def pending(self) -> int:
        """Rows held in memory, not yet in the log (L3)."""
        return sum(len(v) for v in self._pending.values())

    @property
    def buffer(self) -> BufferStatus:
        """The buffer's counts (:class:`BufferStatus`)."""
        return BufferStatus(self.pending, self._max_pending, self._held, self._flushed, self._refused, self._failures, self._last_error)

    def flush(self, session_id: str | None = None) -> list[tuple[str, int]]:
        """Write the rows held since a failed commit (those of ``session_id``, or all),
        in their order, in one transaction per session; return ``(session, seq)`` of
        every row now committed, which counts as its acknowledgement. Needs the
        sessions' locks. When the log still cannot be written the rows stay held and
        ``StoreError`` is raised."""
        sids = [session_id] if session_id is not None else list(self._pending)
        done: list[tuple[str, int]] = []
        for sid in sids:
            rows = self._pending.get(sid)
            if not rows:
                continue
            self._require_lock(sid)
            try:
                with self._tx() as db:
                    new, tip = self._insert_all(db, sid, rows)
            except _WriteFailed as exc:
                self._failures += 1
                self._last_error = str(exc.__cause__)
                raise StoreError(
                    f"flush to {str(self.path)!r} failed: {exc.__cause__}; {self.pending} row(s) still held in memory "
                    f"(bound {self._max_pending}), none acknowledged"
                ) from exc
            del self._pending[sid]
            self._tips[sid] = tip
            self._flushed += len(rows)
            self._acknowledge(sid, rows, new)
            done.extend((sid, r.seq) for r in rows)
        return done

    def _ack_state(self, session_id: str) -> None:
        """Load a session's acknowledged state (rows, highest seq, its digest) and its
        checksum chain's tip from the log."""
        n, q = self.db.execute("SELECT COUNT(*), MAX(seq) FROM measurements WHERE session_id = ?", (session_id,)).fetchone()
        d = ""
        if q is not None:
            row = self.db.execute(
                "SELECT " + ", ".join(COLUMNS) + ", chain FROM measurements WHERE session_id = ? AND seq = ?", (session_id, q)
            ).fetchone()
            d = row_digest(row[:-1])
            self._tips[session_id] = (int(q), str(row[-1]))
        else:
            h = self.db.execute("SELECT id, kind, created, spec, code_hash FROM sessions WHERE id = ?", (session_id,)).fetchone()
            self._tips[session_id] = (-1, chain_seed(*h))
        self._acked[session_id] = (int(n), -1 if q is None else int(q), d)

    def _acknowledge(self, session_id: str, rows: list[MeasurementRow], new: int) -> None:
        """After a commit: count the new rows and journal the session's state (L5)."""
        if not new or self._journal is None:
            return
        n, q, d = self._acked.get(session_id, (0, -1, ""))
        top = max(rows, key=lambda r: r.seq)
        if top.seq > q:
            q, d = top.seq, row_digest(top.as_tuple())
        self._acked[session_id] = (n + new, q, d)
        self._journal.record(session_id, n + new, q, d)

    def rows(self, session_id: str, *, start: int = 0) -> list[MeasurementRow]:
        """All measurements of a session in seq order (those with ``seq >= start``). A
        session whose checksum chain breaks (:attr:`tampered`) raises ``StoreError`` naming
        its first bad row, unless the log was opened with ``salvage`` (then every row is
        returned as stored)."""
        broken = self.tampered.get(session_id)
        if broken is not None and not self.salvage:
            raise StoreError(
                f"{broken.describe()}: its rows are not used (open the log with salvage to read them as stored); "
                "the other sessions of the log are intact"
            )
        cur = self.db.execute(
            "SELECT " + ", ".join(COLUMNS) + " FROM measurements WHERE session_id = ? AND seq >= ? ORDER BY seq", (session_id, int(start))
        )
        out = []
        for r in cur.fetchall():
            d = dict(zip(COLUMNS, r, strict=True))
            d["valid"] = bool(d["valid"])
            out.append(MeasurementRow(**d))
        return out

    def arrays(self, session_id: str) -> dict[str, np.ndarray]:
        """The measurements as columns (NaN for missing values)."""
        rows = self.rows(session_id)
        out: dict[str, np.ndarray] = {}
        for c in COLUMNS:
            vals = [getattr(r, c) for r in rows]
            out[c] = np.asarray([np.nan if v is None else v for v in vals], dtype=np.float64)
        return out

    def export_csv(self, session_id: str, path: str | os.PathLike[str]) -> int:
        """Write the measurements to CSV (:func:`palpate.runs.export.export_csv`); returns rows."""
        return export_csv(self, session_id, path)

    def export_parquet(self, session_id: str, path: str | os.PathLike[str]) -> int:
        """Write the measurements to Parquet (:func:`palpate.runs.export.export_parquet`); returns rows."""
        return export_parquet(self, session_id, path)


def _same(old: Sequence[Any] | None, new: Sequence[Any], *, skip: tuple[int, ...] = ()) -> bool:
    if old is None:
        return False
    for i, (a, b) in enumerate(zip(old, new, strict=True)):
        if i in skip:
            continue
        if isinstance(b, bool):
            b = int(b)
        if a != b and not (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)):
            return False
    return True
