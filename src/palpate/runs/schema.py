"""The session log's SQLite schema, its version, and the row types it stores.

A palpate session log is an SQLite file with ``application_id`` :data:`APPLICATION_ID`
and ``user_version`` :data:`SCHEMA_VERSION`; :data:`SCHEMA` creates its tables and
:data:`MIGRATIONS` bring a log of an older version up to date (a new log is created the
same way, so every log of a version has the same schema text: :func:`expected_objects`).

**The checksum chain.** Every measurement row carries ``chain``, a BLAKE2b digest (128
bits, hex) of the row's :data:`COLUMNS` values (exact binary doubles) and the previous
row's ``chain`` in seq order; the first row's previous digest is :func:`chain_seed` of the session's header
(id, kind, creation time, spec, code hash). Editing, deleting or reordering a row, a
flipped bit in a value, or an edited header breaks the chain from that row on. The chain
is not keyed: it is evidence against accidents and careless edits, not against someone
who recomputes it.
"""

from __future__ import annotations

import functools
import hashlib
import math
import pickle
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from palpate.errors import StoreError

__all__ = [
    "SCHEMA_VERSION",
    "APPLICATION_ID",
    "COLUMNS",
    "SCHEMA",
    "MIGRATIONS",
    "MeasurementRow",
    "SessionInfo",
    "code_hash",
    "row_digest",
    "chain_seed",
    "chain_link",
    "canonical_values",
    "expected_objects",
    "create_schema",
    "migrate",
]

SCHEMA_VERSION = 2
#: Oldest schema version this palpate opens (and migrates at its first write-open).
OLDEST_VERSION = 1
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

SCHEMA = """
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

#: ``{version: statements}`` taking a log from ``version - 1`` to ``version``.
MIGRATIONS: dict[int, tuple[str, ...]] = {
    2: ("ALTER TABLE measurements ADD COLUMN chain TEXT",),
}


def create_schema(con: sqlite3.Connection, version: int = SCHEMA_VERSION) -> None:
    """Create the tables of schema ``version`` on ``con`` (in the caller's transaction)."""
    for stmt in SCHEMA.strip().split(";"):
        if stmt.strip():
            con.execute(stmt)
    for v in range(2, version + 1):
        for stmt in MIGRATIONS[v]:
            con.execute(stmt)


def migrate(con: sqlite3.Connection, old: int) -> list[tuple[str, int]]:
    """Bring a log of schema ``old`` to :data:`SCHEMA_VERSION` on ``con`` (in the
    caller's transaction): run :data:`MIGRATIONS` and compute every session's checksum
    chain from its rows as they are (they could not be verified before). Returns
    ``(session, rows chained)`` of each session."""
    for v in range(old + 1, SCHEMA_VERSION + 1):
        for stmt in MIGRATIONS[v]:
            con.execute(stmt)
    out = []
    for sid, kind, created, spec, code in con.execute("SELECT id, kind, created, spec, code_hash FROM sessions").fetchall():
        prev = chain_seed(sid, kind, created, spec, code)
        rows = con.execute("SELECT " + ", ".join(COLUMNS) + " FROM measurements WHERE session_id = ? ORDER BY seq", (sid,)).fetchall()
        for r in rows:
            prev = chain_link(prev, r)
            con.execute("UPDATE measurements SET chain = ? WHERE session_id = ? AND seq = ?", (prev, sid, r[0]))
        out.append((str(sid), len(rows)))
    con.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
    con.execute("INSERT OR REPLACE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
    return out


@functools.cache
def expected_objects(version: int = SCHEMA_VERSION) -> frozenset[tuple[str, str, str, str | None]]:
    """``(type, name, tbl_name, sql)`` of every ``sqlite_master`` entry a palpate log of
    schema ``version`` holds (tables and their automatic indexes, nothing else)."""
    con = sqlite3.connect(":memory:")
    try:
        create_schema(con, version)
        return frozenset(con.execute("SELECT type, name, tbl_name, sql FROM sqlite_master").fetchall())
    finally:
        con.close()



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
    ``interrupted``, ``complete``; a ``running`` session whose writer is gone reads
    ``interrupted``), reason, number of measurements, registered plane, and ``integrity``:
    "" when its checksum chain holds, else where it breaks."""

    id: str
    kind: str
    created: float
    spec: dict[str, Any]
    code_hash: str
    status: str
    reason: str
    n_measurements: int
    plane: dict[str, Any] | None
    integrity: str = ""



_INT_COLUMNS = frozenset({"seq", "iteration", "batch", "waypoint", "valid"})


def canonical_values(values: Sequence[Any]) -> tuple[Any, ...]:
    """A row's :data:`COLUMNS` values as SQLite stores and returns them (integers in the
    integer columns, floats in the real ones, None); ``TypeError``/``ValueError`` for a
    value of the wrong type (text in a number column)."""
    norm: list[Any] = []
    for c, v in zip(COLUMNS, values, strict=True):
        if v is None:
            norm.append(None)
        elif isinstance(v, str | bytes):
            raise TypeError(f"column {c} holds text {v[:20]!r}")
        else:
            norm.append(int(v) if c in _INT_COLUMNS else float(v))
    return tuple(norm)


def row_digest(values: Sequence[Any]) -> str:
    """A 64-bit digest of a stored row's :data:`COLUMNS` values (as SQLite returns them)."""
    return hashlib.blake2b(repr(canonical_values(values)).encode(), digest_size=8).hexdigest()


def chain_seed(session_id: str, kind: str, created: float, spec: str, code: str) -> str:
    """The digest a session's checksum chain starts from: its header as stored (the
    spec's JSON text as it is in the log)."""
    head = repr(("palpate-chain-1", str(session_id), str(kind), float(created), str(spec), str(code))).encode()
    return hashlib.blake2b(head, digest_size=16).hexdigest()


def chain_link(previous: str, values: Sequence[Any]) -> str:
    """The ``chain`` digest of a row after ``previous``: its :data:`COLUMNS` values as
    SQLite returns them (a new row's through :func:`canonical_values`), serialized
    exactly (pickle protocol 4: doubles as their 8 bytes; written, never read back)."""
    return hashlib.blake2b(previous.encode() + b"|" + pickle.dumps(tuple(values), protocol=4), digest_size=16).hexdigest()


