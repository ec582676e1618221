"""The session store: one SQLite file (WAL) holding sessions and every measurement.

A measurement is durable once :meth:`SessionStore.append` returns: each one is
committed (WAL, ``synchronous=NORMAL`` by default, ``FULL`` on request) before the
caller may use it, and appending is idempotent on ``(session, seq)``, so a resumed run
that replays samples never duplicates them. A session is written by one process at a
time: :meth:`SessionStore.lock` refuses a second writer with "session locked by pid N"
(a lock left by a killed process is taken over once that process is gone). A connection
is never used across ``fork()``.

Files that are not palpate session logs, are corrupt, or have a newer schema fail loudly
(:class:`~palpate.errors.StoreError`, "session log corrupt or unsupported") and are never
modified; :meth:`SessionStore.open_readonly` opens a log read-only for export or salvage.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import math
import os
import socket
import sqlite3
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from palpate.errors import ConfigError, StoreError

__all__ = [
    "SessionStore",
    "SessionInfo",
    "MeasurementRow",
    "SCHEMA_VERSION",
    "APPLICATION_ID",
    "code_hash",
    "COLUMNS",
]

SCHEMA_VERSION = 1
#: SQLite ``application_id`` of a palpate session log ("PALP").
APPLICATION_ID = 0x50414C50
_SQLITE_MAGIC = b"SQLite format 3\x00"

COLUMNS = (
    "seq",
    "t",
    "x",
    "y",
    "z",
    "u",
    "v",
    "depth",
    "value",
    "raw",
    "deflection",
    "target_u",
    "target_v",
    "iteration",
    "batch",
    "waypoint",
    "valid",
)

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE sessions (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    created REAL NOT NULL,
    spec TEXT NOT NULL,
    code_hash TEXT NOT NULL,
    status TEXT NOT NULL,
    reason TEXT NOT NULL DEFAULT '',
    plane TEXT
);
CREATE TABLE measurements (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    seq INTEGER NOT NULL,
    t REAL NOT NULL,
    x REAL, y REAL, z REAL,
    u REAL NOT NULL, v REAL NOT NULL,
    depth REAL,
    value REAL,
    raw REAL,
    deflection REAL,
    target_u REAL, target_v REAL,
    iteration INTEGER NOT NULL,
    batch INTEGER NOT NULL,
    waypoint INTEGER NOT NULL,
    valid INTEGER NOT NULL,
    committed REAL NOT NULL,
    PRIMARY KEY (session_id, seq)
) WITHOUT ROWID;
CREATE TABLE events (
    session_id TEXT NOT NULL,
    t REAL NOT NULL,
    kind TEXT NOT NULL,
    message TEXT NOT NULL
);
CREATE TABLE locks (session_id TEXT PRIMARY KEY, pid INTEGER NOT NULL, host TEXT NOT NULL, t REAL NOT NULL);
"""


def code_hash() -> str:
    """SHA-256 (hex, first 16 characters) of the palpate package's Python sources."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class MeasurementRow:
    """One stored measurement (metres, seconds; ``raw``/``x``... may be None).

    ``valid`` is False for a sample that was kept in the log but not told to the model
    (no contact, outside the workspace, non-finite).
    """

    seq: int
    t: float
    x: float | None
    y: float | None
    z: float | None
    u: float
    v: float
    depth: float | None
    value: float | None
    raw: float | None
    deflection: float | None
    target_u: float | None
    target_v: float | None
    iteration: int
    batch: int
    waypoint: int
    valid: bool

    def __post_init__(self) -> None:
        if not (isinstance(self.seq, int) and self.seq >= 0):
            raise StoreError(f"seq must be an integer >= 0; got {self.seq!r}")
        for name in ("t", "u", "v"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise StoreError(f"measurement {self.seq}: {name} must be finite; got {v!r}")

    def as_tuple(self) -> tuple[Any, ...]:
        return tuple(getattr(self, c) for c in COLUMNS)


@dataclass(frozen=True)
class SessionInfo:
    """A session's header: id, kind (``adaptive``, ``raster``, ``recording``), creation
    time (s since the epoch), its spec (JSON), code hash, status (``created``, ``running``,
    ``interrupted``, ``complete``), reason, number of measurements, registered plane."""

    id: str
    kind: str
    created: float
    spec: dict[str, Any]
    code_hash: str
    status: str
    reason: str
    n_measurements: int
    plane: dict[str, Any] | None


def _corrupt(path: Path, why: str) -> StoreError:
    return StoreError(f"session log corrupt or unsupported: {str(path)!r}: {why}; the file was not modified")


class SessionStore:
    """A palpate session log at ``path`` (created if missing and ``create``).

    ``synchronous``: ``"NORMAL"`` (default; with WAL it survived SIGKILL with every
    committed row intact) or ``"FULL"`` (also durable across power loss).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        create: bool = True,
        readonly: bool = False,
        synchronous: str = "NORMAL",
        busy_timeout: float = 10.0,
    ) -> None:
        if synchronous not in ("NORMAL", "FULL"):
            raise ConfigError(f"synchronous must be 'NORMAL' or 'FULL'; got {synchronous!r}")
        self.path = Path(path)
        self.readonly = readonly
        self._pid = os.getpid()
        exists = self.path.exists()
        if not exists and (readonly or not create):
            raise StoreError(f"no session log at {str(self.path)!r}")
        if exists:
            self._check_header()
        try:
            if readonly:
                uri = f"file:{self.path.resolve()}?mode=ro"
                self._db = sqlite3.connect(uri, uri=True, timeout=busy_timeout, isolation_level=None)
            else:
                self._db = sqlite3.connect(str(self.path), timeout=busy_timeout, isolation_level=None)
        except sqlite3.Error as exc:
            raise _corrupt(self.path, str(exc)) from exc
        try:
            if exists:
                self._check_schema()
            else:
                self._create()
            if not readonly:
                mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
                if str(mode).lower() != "wal":
                    raise StoreError(f"could not put {str(self.path)!r} in WAL mode (got {mode!r})")
                self._db.execute(f"PRAGMA synchronous={synchronous}")
        except sqlite3.DatabaseError as exc:
            self._db.close()
            raise _corrupt(self.path, str(exc)) from exc
        except StoreError:
            self._db.close()
            raise
        self._locks: set[str] = set()

    @classmethod
    def open_readonly(cls, path: str | os.PathLike[str]) -> SessionStore:
        """Open an existing log read-only (export, salvage, a dashboard)."""
        return cls(path, readonly=True)

    # --- opening ---------------------------------------------------------------------
    def _check_header(self) -> None:
        try:
            with open(self.path, "rb") as f:
                head = f.read(100)
        except OSError as exc:
            raise StoreError(f"cannot read session log {str(self.path)!r}: {exc}") from exc
        if len(head) < 100 or not head.startswith(_SQLITE_MAGIC):
            raise _corrupt(self.path, "not an SQLite database (bad or missing header)")
        app = int.from_bytes(head[68:72], "big")
        if app != APPLICATION_ID:
            raise _corrupt(self.path, f"application_id {app:#x} is not a palpate session log ({APPLICATION_ID:#x})")

    def _check_schema(self) -> None:
        app = self._db.execute("PRAGMA application_id").fetchone()[0]
        if app != APPLICATION_ID:
            raise _corrupt(self.path, f"application_id {app:#x} is not a palpate session log")
        ver = self._db.execute("PRAGMA user_version").fetchone()[0]
        if ver != SCHEMA_VERSION:
            raise _corrupt(self.path, f"schema version {ver}; this palpate reads version {SCHEMA_VERSION}")
        res = [r[0] for r in self._db.execute("PRAGMA quick_check").fetchall()]
        if res != ["ok"]:
            raise _corrupt(self.path, f"quick_check: {'; '.join(map(str, res[:3]))}")
        names = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        need = {"meta", "sessions", "measurements", "events", "locks"}
        if not need <= names:
            raise _corrupt(self.path, f"missing tables {sorted(need - names)}")

    def _create(self) -> None:
        self._db.execute(f"PRAGMA application_id={APPLICATION_ID}")
        self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        self._db.execute("PRAGMA journal_mode=WAL")
        script = _SCHEMA.replace("CREATE TABLE", "CREATE TABLE IF NOT EXISTS")
        self._db.executescript(
            "BEGIN IMMEDIATE;\n" + script + f"\nINSERT OR REPLACE INTO meta VALUES ('schema_version', '{SCHEMA_VERSION}');\n"
            f"INSERT OR REPLACE INTO meta VALUES ('created', '{time.time()!r}');\nCOMMIT;"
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
        db = self.db
        if self.readonly:
            raise StoreError(f"session log {str(self.path)!r} is open read-only")
        db.execute("BEGIN IMMEDIATE")
        try:
            yield db
        except BaseException:
            db.execute("ROLLBACK")
            raise
        else:
            db.execute("COMMIT")

    def close(self) -> None:
        if os.getpid() != self._pid:
            return
        for sid in list(self._locks):
            with contextlib.suppress(Exception):
                self.release(sid)
        self._db.close()

    def __enter__(self) -> SessionStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def integrity_check(self) -> str:
        """``PRAGMA integrity_check`` ('ok' when sound)."""
        rows = self.db.execute("PRAGMA integrity_check").fetchall()
        return "; ".join(str(r[0]) for r in rows)

    # --- sessions ---------------------------------------------------------------------
    def create_session(self, kind: str, spec: dict[str, Any], *, session_id: str | None = None) -> str:
        """Create a session of ``kind`` with its JSON ``spec``; returns its id."""
        sid = session_id or uuid.uuid4().hex[:12]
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
        return SessionInfo(r[0], r[1], r[2], json.loads(r[3]), r[4], r[5], r[6], int(n), json.loads(r[7]) if r[7] else None)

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

    # --- locking ----------------------------------------------------------------------
    def lock(self, session_id: str) -> contextlib.AbstractContextManager[None]:
        """Hold the writer's lock on a session for a ``with`` block."""

        @contextlib.contextmanager
        def cm() -> Iterator[None]:
            self.acquire(session_id)
            try:
                yield
            finally:
                self.release(session_id)

        return cm()

    def acquire(self, session_id: str) -> None:
        """Take the writer's lock; ``StoreError("session ... locked by pid N")`` if a live
        process holds it."""
        self.info(session_id)
        me, host = os.getpid(), socket.gethostname()
        with self._tx() as db:
            r = db.execute("SELECT pid, host FROM locks WHERE session_id = ?", (session_id,)).fetchone()
            if r is not None and int(r[0]) != me:
                pid, h = int(r[0]), str(r[1])
                if h != host or _pid_alive(pid):
                    raise StoreError(f"session {session_id} locked by pid {pid} on {h}; is another palpate running it?")
            db.execute("INSERT OR REPLACE INTO locks VALUES (?, ?, ?, ?)", (session_id, me, host, time.time()))
        self._locks.add(session_id)

    def release(self, session_id: str) -> None:
        with self._tx() as db:
            db.execute("DELETE FROM locks WHERE session_id = ? AND pid = ?", (session_id, os.getpid()))
        self._locks.discard(session_id)

    def _require_lock(self, session_id: str) -> None:
        if session_id not in self._locks:
            raise StoreError(f"session {session_id} is not locked by this process (pid {os.getpid()}); call lock() first")

    # --- measurements ------------------------------------------------------------------
    def append(self, session_id: str, row: MeasurementRow) -> bool:
        """Commit one measurement; True if new, False if the identical row was there.

        Idempotent on ``(session, seq)``: an identical row is a no-op; a different row
        with the same seq raises ``StoreError`` (a replay that diverged).
        """
        return self.append_many(session_id, [row]) == 1

    def append_many(self, session_id: str, rows: Sequence[MeasurementRow]) -> int:
        """Commit ``rows`` in one transaction; returns how many were new."""
        self._require_lock(session_id)
        now = time.time()
        new = 0
        try:
            with self._tx() as db:
                for row in rows:
                    cur = db.execute(
                        "INSERT OR IGNORE INTO measurements (session_id, " + ", ".join(COLUMNS) + ", committed) "
                        "VALUES (?, " + ", ".join("?" * len(COLUMNS)) + ", ?)",
                        (session_id, *row.as_tuple(), now),
                    )
                    if cur.rowcount == 1:
                        new += 1
                        continue
                    old = db.execute(
                        "SELECT " + ", ".join(COLUMNS) + " FROM measurements WHERE session_id = ? AND seq = ?",
                        (session_id, row.seq),
                    ).fetchone()
                    if not _same(old, row.as_tuple(), skip=(1,)):
                        raise StoreError(
                            f"session {session_id}: measurement seq {row.seq} is already stored with different values "
                            "(a replay diverged from the log); nothing was written"
                        )
        except sqlite3.OperationalError as exc:
            raise StoreError(f"could not commit to {str(self.path)!r}: {exc} (the robot must stop)") from exc
        return new

    def rows(self, session_id: str) -> list[MeasurementRow]:
        """All measurements of a session in seq order."""
        cur = self.db.execute(
            "SELECT " + ", ".join(COLUMNS) + " FROM measurements WHERE session_id = ? ORDER BY seq", (session_id,)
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

    # --- export -------------------------------------------------------------------------
    def export_csv(self, session_id: str, path: str | os.PathLike[str]) -> int:
        """Write the measurements to CSV (one row each, columns :data:`COLUMNS`); returns rows."""
        rows = self.rows(session_id)
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(COLUMNS)
            for r in rows:
                w.writerow(["" if v is None else (int(v) if isinstance(v, bool) else v) for v in r.as_tuple()])
        return len(rows)

    def export_parquet(self, session_id: str, path: str | os.PathLike[str]) -> int:
        """Write the measurements to Parquet (needs ``pyarrow``: ``pip install palpate[parquet]``)."""
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError as exc:
            raise ConfigError("Parquet export needs pyarrow: pip install 'palpate[parquet]'") from exc
        rows = self.rows(session_id)
        cols: dict[str, list[Any]] = {c: [getattr(r, c) for r in rows] for c in COLUMNS}
        info = self.info(session_id)
        table = pa.table(cols).replace_schema_metadata(
            {"palpate_session": session_id, "palpate_spec": json.dumps(info.spec), "palpate_code_hash": info.code_hash}
        )
        pq.write_table(table, str(path))
        return len(rows)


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


def _pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
        return state not in ("Z", "X")
    except (OSError, IndexError):
        return True
